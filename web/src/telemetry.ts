// Stored telemetry (SI, nulls where the sensor gave nothing) as the plots' columns in UI
// units, with the phase boundaries: the session page replays it in the live view's plots.
import { COLUMNS, type PhaseMarker } from './columns';
import type { TelemetryDoc } from './types';
import { deg, mm } from './units';

export type Col = (number | null)[];

/** Stored telemetry (SI) as plot columns (UI units) and phase boundaries. */
export function telemetryColumns(doc: TelemetryDoc): { cols: Col[]; markers: PhaseMarker[] } {
  const cols: Col[] = Array.from({ length: COLUMNS }, () => []);
  const markers: PhaseMarker[] = [];
  const scale = (v: number | null, f: (x: number) => number) => (v === null ? null : f(v));
  let prevT: number | null = null;
  for (const s of doc.samples) {
    if (markers.at(-1)?.phase !== s.phase) markers.push({ t: s.t_s, phase: s.phase, gapFrom: prevT });
    prevT = s.t_s;
    const row: (number | null)[] = [
      s.t_s,
      s.force_n[0],
      s.force_n[1],
      s.force_n[2],
      scale(s.theta_x_rad, deg),
      scale(s.theta_y_rad, deg),
      scale(s.depth_m, mm),
      scale(s.twist_linear_m_s[0], mm),
      scale(s.twist_linear_m_s[1], mm),
      scale(s.twist_linear_m_s[2], mm),
      scale(s.twist_angular_rad_s[0], deg),
      scale(s.twist_angular_rad_s[1], deg),
      scale(s.twist_angular_rad_s[2], deg),
    ];
    row.forEach((v, c) => cols[c]?.push(v));
  }
  return { cols, markers };
}

