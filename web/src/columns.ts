// The plots' data layout, apart from uPlot so that the data handling is testable in node.
import type { SessionState } from './types';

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
} as const;
export const COLUMNS = 13;

/** A phase boundary: the first sample of a new phase, at controller time `t`. */
export interface PhaseMarker {
  t: number;
  phase: SessionState;
  /** The previous sample's time, when no samples came between (charging). */
  gapFrom?: number | null;
}

