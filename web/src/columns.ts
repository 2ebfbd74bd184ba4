// The plots' data layout, apart from uPlot so that the data handling is testable in node.
import type { SessionState, TelemetrySample } from './types';
import { deg, mm } from './units';

/** Column order of the data handed to the plots (UI units: N, deg, mm, mm/s, deg/s). */
export const COL = {
  t: 0,
  fx: 1,
  fy: 2,
  fz: 3,
  thx: 4,
  thy: 5,
  depth: 6,
  vx: 7,
  vy: 8,
  vz: 9,
  wx: 10,
  wy: 11,
  wz: 12,
  trueThx: 13,
  trueThy: 14,
} as const;
export const COLUMNS = 15;

/** A phase boundary: the first sample of a new phase, at controller time `t`. */
export interface PhaseMarker {
  t: number;
  phase: SessionState;
  /** The previous sample's time, when no samples came between (charging). */
  gapFrom?: number | null;
}

/**
 * A sample's values in the plots' column order and UI units (`null` stays `null`): the
 * one place a sample becomes a plot row, for the live view and the session page alike.
 */
export function plotRow(s: TelemetrySample): (number | null)[] {
  const scale = (v: number | null, f: (x: number) => number) => (v === null ? null : f(v));
  const [vx, vy, vz] = s.twist_linear_m_s;
  const [wx, wy, wz] = s.twist_angular_rad_s;
  return [
    s.t_s,
    s.force_n[0],
    s.force_n[1],
    s.force_n[2],
    scale(s.theta_x_rad, deg),
    scale(s.theta_y_rad, deg),
    scale(s.depth_m, mm),
    scale(vx, mm),
    scale(vy, mm),
    scale(vz, mm),
    scale(wx, deg),
    scale(wy, deg),
    scale(wz, deg),
    scale(s.true_theta_x_rad, deg),
    scale(s.true_theta_y_rad, deg),
  ];
}
