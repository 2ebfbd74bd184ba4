// The three plots of a charge — forces with the F_z reference, tilt angles and depth,
// the commanded twist — drawn by uPlot. The live view and the session page share them,
// so a replayed session looks exactly like the one the operator watched.
import uPlot from 'uplot';
import 'uplot/dist/uPlot.min.css';
import type { SessionState } from './types';

import { COL, type PhaseMarker } from './columns';

export { COL, COLUMNS, type PhaseMarker } from './columns';

type Column = ArrayLike<number | null>;

// Okabe–Ito colours: distinguishable with the common colour-vision deficiencies.
const BLUE = '#0072B2';
const VERMILLION = '#D55E00';
const GREEN = '#009E73';
const PURPLE = '#CC79A7';
const ORANGE = '#B26B00';
const SKY = '#3A8FBF';

const PHASE_LABEL: Partial<Record<SessionState, string>> = {
  plugging_in: 'plug-in',
  charging: 'charging',
  plugging_out: 'plug-out',
};

interface ChartSpec {
  title: string;
  cols: number[];
  series: uPlot.Series[];
  axes: uPlot.Axis[];
  scales: Record<string, uPlot.Scale>;
  reference?: boolean;
  /** Columns shown only while they hold a value (the true angles: a simulated station's). */
  optional?: number[];
}

function line(label: string, stroke: string, scale: string, dash?: number[]): uPlot.Series {
  return { label, stroke, scale, width: 1.5, points: { show: false }, ...(dash ? { dash } : {}) };
}

const SPECS: ChartSpec[] = [
  {
    title: 'Force in the charger frame (N)',
    cols: [COL.t, COL.fx, COL.fy, COL.fz],
    series: [line('Fx (N)', BLUE, 'N'), line('Fy (N)', VERMILLION, 'N'), line('Fz (N)', GREEN, 'N')],
    axes: [{ scale: 'N', label: 'N' }],
    scales: { N: {} },
    reference: true,
  },
  {
    title:
      "Charger's tilt against the camera's socket estimate and, on a simulated station, " +
      'against the true socket (deg); insertion depth (mm)',
    cols: [COL.t, COL.thx, COL.thy, COL.trueThx, COL.trueThy, COL.depth],
    series: [
      line('θx vs estimate (deg)', BLUE, 'deg'),
      line('θy vs estimate (deg)', VERMILLION, 'deg'),
      line('θx vs true socket (deg)', BLUE, 'deg', [2, 2]),
      line('θy vs true socket (deg)', VERMILLION, 'deg', [2, 2]),
      line('depth (mm)', GREEN, 'mm', [6, 3]),
    ],
    axes: [
      { scale: 'deg', label: 'deg' },
      { scale: 'mm', label: 'mm', side: 1, grid: { show: false } },
    ],
    scales: { deg: {}, mm: {} },
    optional: [COL.trueThx, COL.trueThy],
  },
  {
    title: 'Commanded twist: linear (mm/s), angular (deg/s)',
    cols: [COL.t, COL.vx, COL.vy, COL.vz, COL.wx, COL.wy, COL.wz],
    series: [
      line('vx (mm/s)', BLUE, 'mm/s'),
      line('vy (mm/s)', VERMILLION, 'mm/s'),
      line('vz (mm/s)', GREEN, 'mm/s'),
      line('ωx (deg/s)', PURPLE, 'deg/s', [4, 3]),
      line('ωy (deg/s)', ORANGE, 'deg/s', [4, 3]),
      line('ωz (deg/s)', SKY, 'deg/s', [4, 3]),
    ],
    axes: [
      { scale: 'mm/s', label: 'mm/s' },
      { scale: 'deg/s', label: 'deg/s', side: 1, grid: { show: false } },
    ],
    scales: { 'mm/s': {}, 'deg/s': {} },
  },
];

/** Whether a column holds any finite value. */
function hasValue(col: Column): boolean {
  for (let i = 0; i < col.length; i++) {
    const v = col[i];
    if (v !== null && v !== undefined && Number.isFinite(v)) return true;
  }
  return false;
}

export class PlotSet {
  private readonly charts: uPlot[] = [];
  private readonly observer: ResizeObserver | null;
  private markers: PhaseMarker[] = [];
  private fRef: number | null = null;
  /** Seconds of the newest data to show (live); null shows everything (replay). */
  windowS: number | null;
  private points = 0;

  constructor(container: HTMLElement, windowS: number | null) {
    this.windowS = windowS;
    const width = Math.max(280, container.clientWidth || 600);
    for (const spec of SPECS) {
      const figure = document.createElement('figure');
      figure.className = 'plot';
      const caption = document.createElement('figcaption');
      caption.textContent = spec.title;
      figure.append(caption);
      container.append(figure);
      const opts: uPlot.Options = {
        width,
        height: 200,
        // Controller seconds, not wall-clock dates.
        scales: {
          x: {
            time: false,
            range: (_u, min, max) => {
              const w = this.windowS;
              return w === null || max - min <= w ? [min, max] : [max - w, max];
            },
          },
          ...spec.scales,
          // The force axis always shows the F_z reference of the phases on screen, so
          // the plateau can be read against it even before F_z reaches it.
          ...(spec.reference
            ? {
                N: {
                  range: (_u: uPlot, min: number, max: number): uPlot.Range.MinMax => {
                    const [lo, hi] = this.referenceSpan();
                    const a = Math.min(min, lo);
                    const b = Math.max(max, hi);
                    const pad = (b - a) * 0.05 || 1;
                    return [a - pad, b + pad];
                  },
                },
              }
            : {}),
        },
        series: [{ label: 't (s)', value: (_u, v) => (v == null ? '–' : v.toFixed(2)) }, ...spec.series],
        axes: [{ label: 't (s)' }, ...spec.axes],
        legend: { live: true },
        cursor: { drag: { x: true, y: false } },
        hooks: { draw: [(u) => this.decorate(u, spec.reference === true)] },
      };
      const data = spec.cols.map(() => [] as number[]) as unknown as uPlot.AlignedData;
      this.charts.push(new uPlot(opts, data, figure));
    }
    this.observer =
      typeof ResizeObserver === 'undefined'
        ? null
        : new ResizeObserver(() => {
            const w = Math.max(280, container.clientWidth);
            for (const c of this.charts) if (c.width !== w) c.setSize({ width: w, height: 200 });
          });
    this.observer?.observe(container);
  }

  /** Points in the plots now (what the tests watch grow). */
  get length(): number {
    return this.points;
  }

  /**
   * New data: `cols` in [`COL`] order (typed-array views from the ring buffer, or
   * arrays with nulls for gaps in stored telemetry), the phase boundaries, and the
   * reference force F_ref (N; drawn as −F_ref plugging in, +F_ref plugging out).
   */
  setData(cols: Column[], markers: PhaseMarker[], fRefN: number | null): void {
    this.markers = markers;
    this.fRef = fRefN;
    this.points = cols[0]?.length ?? 0;
    SPECS.forEach((spec, i) => {
      const data = spec.cols.map((c) => cols[c] ?? []) as unknown as uPlot.AlignedData;
      const chart = this.charts[i];
      chart?.setData(data);
      // A series the station cannot know (no true socket on a real station) is hidden,
      // legend entry and all, rather than drawn as an empty line.
      spec.cols.forEach((c, k) => {
        if (!chart || !spec.optional?.includes(c)) return;
        const show = hasValue(cols[c] ?? []);
        if (chart.series[k]?.show !== show) chart.setSeries(k, { show });
      });
    });
  }

  /** The F_z references drawn now (N): −F_ref if plugging in is on screen, +F_ref if out. */
  private referenceSpan(): [number, number] {
    let lo = 0;
    let hi = 0;
    if (this.fRef !== null) {
      for (const m of this.markers) {
        if (m.phase === 'plugging_in') lo = -this.fRef;
        if (m.phase === 'plugging_out') hi = this.fRef;
      }
    }
    return [lo, hi];
  }

  destroy(): void {
    this.observer?.disconnect();
    for (const c of this.charts) c.destroy();
    this.charts.length = 0;
  }

  /** Phase boundaries on every plot; the F_z reference on the force plot. */
  private decorate(u: uPlot, reference: boolean): void {
    const ctx = u.ctx;
    const { left, top, width, height } = u.bbox;
    const xMin = u.scales.x?.min;
    const xMax = u.scales.x?.max;
    if (xMin == null || xMax == null) return;
    const px = (t: number) => u.valToPos(t, 'x', true);
    ctx.save();
    ctx.beginPath();
    ctx.rect(left, top, width, height);
    ctx.clip();
    ctx.font = `${Math.round(11 * devicePixelRatio)}px system-ui, sans-serif`;
    // uPlot leaves its axis text alignment on the context.
    ctx.textAlign = 'left';
    ctx.textBaseline = 'alphabetic';
    let lastLabelX = -Infinity;
    let labelRow = 0;
    ctx.fillStyle = '#333';
    ctx.strokeStyle = '#555';
    ctx.lineWidth = devicePixelRatio;
    ctx.setLineDash([2 * devicePixelRatio, 3 * devicePixelRatio]);
    for (const m of this.markers) {
      // No samples between two motion phases (the car charging): shade the gap, so the
      // straight line across it is not read as a measurement.
      if (m.gapFrom != null && m.t - m.gapFrom > 0.05 && m.t >= xMin && m.gapFrom <= xMax) {
        const x0 = px(Math.max(m.gapFrom, xMin));
        ctx.fillStyle = 'rgba(0,0,0,0.07)';
        ctx.fillRect(x0, top, px(Math.min(m.t, xMax)) - x0, height);
        ctx.fillStyle = '#333';
      }
      if (m.t < xMin || m.t > xMax) continue;
      const x = px(m.t);
      ctx.beginPath();
      ctx.moveTo(x, top);
      ctx.lineTo(x, top + height);
      ctx.stroke();
      // Phases a moment apart (preparing, approaching, plugging in) would print over
      // each other: step the label down a row instead.
      labelRow = x - lastLabelX < 80 * devicePixelRatio ? (labelRow + 1) % 3 : 0;
      lastLabelX = x;
      ctx.fillText(PHASE_LABEL[m.phase] ?? m.phase.replace('_', ' '), x + 3 * devicePixelRatio, top + (12 + 12 * labelRow) * devicePixelRatio);
    }
    if (reference && this.fRef !== null) {
      ctx.strokeStyle = '#000';
      ctx.lineWidth = 1.5 * devicePixelRatio;
      ctx.setLineDash([8 * devicePixelRatio, 4 * devicePixelRatio]);
      this.markers.forEach((m, i) => {
        const sign = m.phase === 'plugging_in' ? -1 : m.phase === 'plugging_out' ? 1 : 0;
        if (sign === 0 || this.fRef === null) return;
        const end = this.markers[i + 1]?.t ?? xMax;
        const y = u.valToPos(sign * this.fRef, 'N', true);
        ctx.beginPath();
        ctx.moveTo(px(Math.max(m.t, xMin)), y);
        ctx.lineTo(px(Math.min(end, xMax)), y);
        ctx.stroke();
        ctx.fillText(`Fz ref ${sign < 0 ? '−' : '+'}${this.fRef.toFixed(1)} N`, px(Math.max(m.t, xMin)) + 3 * devicePixelRatio, y - 4 * devicePixelRatio);
      });
    }
    ctx.restore();
  }
}

/**
 * A stored charge: the EVSE's power (kW) and the energy delivered so far (Wh) against
 * the seconds since charging began. One chart, drawn once (the session page).
 */
export class ChargingPlot {
  private readonly chart: uPlot;
  private readonly observer: ResizeObserver | null;
  private points = 0;

  constructor(container: HTMLElement) {
    const width = Math.max(280, container.clientWidth || 600);
    const figure = document.createElement('figure');
    figure.className = 'plot';
    const caption = document.createElement('figcaption');
    caption.textContent = 'Charging: power (kW) and energy delivered (Wh)';
    figure.append(caption);
    container.append(figure);
    const opts: uPlot.Options = {
      width,
      height: 200,
      scales: { x: { time: false }, kW: { range: (_u, _min, max) => [0, Math.max(1, max * 1.1)] }, Wh: {} },
      series: [
        { label: 't (s)', value: (_u, v) => (v == null ? '–' : v.toFixed(1)) },
        line('power (kW)', BLUE, 'kW'),
        line('energy (Wh)', GREEN, 'Wh', [6, 3]),
      ],
      axes: [
        { label: 's since charging began' },
        { scale: 'kW', label: 'kW' },
        { scale: 'Wh', label: 'Wh', side: 1, grid: { show: false } },
      ],
      legend: { live: true },
      cursor: { drag: { x: true, y: false } },
    };
    this.chart = new uPlot(opts, [[], [], []] as unknown as uPlot.AlignedData, figure);
    this.observer =
      typeof ResizeObserver === 'undefined'
        ? null
        : new ResizeObserver(() => {
            const w = Math.max(280, container.clientWidth);
            if (this.chart.width !== w) this.chart.setSize({ width: w, height: 200 });
          });
    this.observer?.observe(container);
  }

  get length(): number {
    return this.points;
  }

  /** Time (s), power (kW), energy (Wh): nulls where the meter gave nothing. */
  setData(t: Column, kw: Column, wh: Column): void {
    this.points = t.length;
    this.chart.setData([t, kw, wh] as unknown as uPlot.AlignedData);
  }

  destroy(): void {
    this.observer?.disconnect();
    this.chart.destroy();
  }
}
