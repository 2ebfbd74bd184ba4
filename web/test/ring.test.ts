import { describe, expect, it } from 'vitest';
import { RingBuffer } from '../src/ring';

describe('RingBuffer', () => {
  it('keeps rows in order until it is full', () => {
    const r = new RingBuffer(4, 2);
    r.push([1, 10]);
    r.push([2, 20]);
    expect(r.length).toBe(2);
    expect(Array.from(r.column(0))).toEqual([1, 2]);
    expect(Array.from(r.column(1))).toEqual([10, 20]);
    expect(r.first(0)).toBe(1);
    expect(r.last(1)).toBe(20);
  });

  it('overwrites the oldest rows and stays contiguous at every write position', () => {
    const r = new RingBuffer(5, 1);
    for (let i = 0; i < 23; i++) {
      r.push([i]);
      const want = Array.from({ length: Math.min(i + 1, 5) }, (_, k) => i - Math.min(i, 4) + k);
      expect(Array.from(r.column(0))).toEqual(want);
      expect(r.last(0)).toBe(i);
    }
    expect(r.length).toBe(5);
    expect(r.pushed).toBe(23);
  });

  it('never grows: the memory is allocated once', () => {
    const r = new RingBuffer(1000, 3);
    const before = r.column(0).buffer;
    for (let i = 0; i < 100_000; i++) r.push([i, -i, i * 2]);
    expect(r.column(0).buffer).toBe(before);
    expect(r.column(0).buffer.byteLength).toBe(2 * 1000 * 8);
    expect(r.length).toBe(1000);
    expect(r.first(0)).toBe(99_000);
    expect(r.last(2)).toBe(2 * 99_999);
  });

  it('views are zero-copy and give uPlot one array per column', () => {
    const r = new RingBuffer(3, 2);
    r.push([1, 2]);
    const cols = r.columnsView();
    expect(cols).toHaveLength(2);
    expect(cols[1]).toBeInstanceOf(Float64Array);
    expect(Array.from(cols[1] ?? [])).toEqual([2]);
  });

  it('fills missing values with NaN, clears, and refuses a bad capacity', () => {
    const r = new RingBuffer(2, 2);
    r.push([1]);
    expect(Number.isNaN(r.last(1))).toBe(true);
    r.clear();
    expect(r.length).toBe(0);
    expect(r.last(0)).toBeUndefined();
    expect(r.column(0)).toHaveLength(0);
    expect(() => new RingBuffer(0, 1)).toThrow(RangeError);
    expect(() => new RingBuffer(2.5, 1)).toThrow(RangeError);
    expect(() => r.column(5)).toThrow(RangeError);
  });
});
