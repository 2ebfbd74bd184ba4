/**
 * A fixed-capacity, column-oriented ring buffer of numbers for the live plots.
 *
 * Why this shape: the live stream runs at 100–500 Hz for hours, so memory must not
 * grow (a fixed capacity; the oldest rows are overwritten), and each animation frame
 * hands uPlot one array per series without copying. Every value is written twice, at
 * `i` and `i + capacity` of a buffer twice the capacity long, so the newest `length`
 * rows are always one contiguous `subarray` whatever the write position.
 */
export class RingBuffer {
  readonly capacity: number;
  readonly columns: number;
  private readonly data: Float64Array[];
  private head = 0;
  private count = 0;
  private pushedTotal = 0;

  constructor(capacity: number, columns: number) {
    if (!Number.isInteger(capacity) || capacity < 1) {
      throw new RangeError(`capacity must be a positive integer, got ${capacity}`);
    }
    if (!Number.isInteger(columns) || columns < 1) {
      throw new RangeError(`columns must be a positive integer, got ${columns}`);
    }
    this.capacity = capacity;
    this.columns = columns;
    this.data = Array.from({ length: columns }, () => new Float64Array(2 * capacity));
  }

  /** Rows held now (at most `capacity`). */
  get length(): number {
    return this.count;
  }

  /** Rows ever pushed since the last `clear` (keeps counting past the capacity). */
  get pushed(): number {
    return this.pushedTotal;
  }

  /** Appends one row; `row[c]` for each column (missing values become NaN). */
  push(row: ArrayLike<number>): void {
    const h = this.head;
    const cap = this.capacity;
    for (let c = 0; c < this.columns; c++) {
      const v = c < row.length ? (row[c] as number) : Number.NaN;
      const col = this.data[c] as Float64Array;
      col[h] = v;
      col[h + cap] = v;
    }
    this.head = h + 1 === cap ? 0 : h + 1;
    if (this.count < cap) this.count++;
    this.pushedTotal++;
  }

  /** Column `c`, oldest to newest, as a view (valid until the next push or clear). */
  column(c: number): Float64Array {
    const col = this.data[c];
    if (col === undefined) throw new RangeError(`no column ${c}`);
    let start = this.head - this.count;
    if (start < 0) start += this.capacity;
    return col.subarray(start, start + this.count);
  }

  /** Every column, as uPlot takes its data. */
  columnsView(): Float64Array[] {
    const out: Float64Array[] = [];
    for (let c = 0; c < this.columns; c++) out.push(this.column(c));
    return out;
  }

  /** The newest value of column `c`, or undefined when empty. */
  last(c: number): number | undefined {
    if (this.count === 0) return undefined;
    const i = this.head === 0 ? this.capacity - 1 : this.head - 1;
    return this.data[c]?.[i];
  }

  /** The oldest value of column `c`, or undefined when empty. */
  first(c: number): number | undefined {
    if (this.count === 0) return undefined;
    return this.column(c)[0];
  }

  clear(): void {
    this.head = 0;
    this.count = 0;
    this.pushedTotal = 0;
  }
}
