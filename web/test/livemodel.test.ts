import { describe, expect, it } from 'vitest';
import { COL, COLUMNS } from '../src/columns';
import { LiveModel } from '../src/livemodel';
import type { SampleMessage } from '../src/messages';
import { telemetryColumns } from '../src/telemetry';
import type { SessionState } from '../src/types';

function sample(session: string, t: number, phase: SessionState = 'plugging_in'): SampleMessage {
  return {
    type: 'sample',
    session_id: session,
    t_s: t,
    phase,
    force_n: [1, 2, -20],
    torque_nm: [0, 0, 0],
    theta_x_rad: Math.PI / 180,
    theta_y_rad: -Math.PI / 90,
    yaw_rad: 0,
    true_theta_x_rad: (3 * Math.PI) / 180,
    true_theta_y_rad: null,
    true_yaw_rad: null,
    depth_m: 0.0125,
    twist_linear_m_s: [0.001, 0, 0.004],
    twist_angular_rad_s: [Math.PI / 180, 0, 0],
  };
}

describe('LiveModel', () => {
  it('stores samples in UI units: degrees, millimetres', () => {
    const m = new LiveModel(8);
    m.add(sample('a', 1));
    expect(m.ring.last(COL.thx)).toBeCloseTo(1);
    expect(m.ring.last(COL.thy)).toBeCloseTo(-2);
    expect(m.ring.last(COL.depth)).toBeCloseTo(12.5);
    expect(m.ring.last(COL.vx)).toBeCloseTo(1);
    expect(m.ring.last(COL.vz)).toBeCloseTo(4);
    expect(m.ring.last(COL.wx)).toBeCloseTo(1);
    expect(m.ring.last(COL.fz)).toBe(-20);
    // The true angle where the station knows it; NaN (no point) where it does not.
    expect(m.ring.last(COL.trueThx)).toBeCloseTo(3);
    expect(m.ring.last(COL.trueThy)).toBeNaN();
    expect(m.dirty).toBe(true);
  });

  it('marks phase boundaries, with the gap of the charging between', () => {
    const m = new LiveModel(100);
    for (let i = 0; i < 5; i++) m.add(sample('a', i * 0.01));
    for (let i = 0; i < 5; i++) m.add(sample('a', 3 + i * 0.01, 'plugging_out'));
    expect(m.markers.map((x) => [x.phase, x.t])).toEqual([
      ['plugging_in', 0],
      ['plugging_out', 3],
    ]);
    expect(m.markers[1]?.gapFrom).toBeCloseTo(0.04);
  });

  it('starts over for a new session or a clock that goes back', () => {
    const m = new LiveModel(100);
    m.add(sample('a', 5));
    m.add(sample('a', 6));
    m.add(sample('b', 7));
    expect(m.ring.length).toBe(1);
    expect(m.sessionId).toBe('b');
    m.add(sample('b', 2));
    expect(m.ring.length).toBe(1);
    expect(m.received).toBe(4);
  });

  it('stays bounded over a long stream and forgets boundaries that scrolled out', () => {
    const m = new LiveModel(1000);
    const phases: SessionState[] = ['plugging_in', 'plugging_out'];
    for (let i = 0; i < 200_000; i++) m.add(sample('a', i / 500, phases[Math.floor(i / 300) % 2]));
    expect(m.ring.length).toBe(1000);
    expect(m.markers.length).toBeLessThanOrEqual(5);
    // The oldest sample lies inside the first boundary kept.
    expect(m.markers[0]?.t).toBeLessThanOrEqual(m.ring.first(COL.t) ?? 0);
  });
});

describe('one sample, one plot row', () => {
  it('gives the live view and the session page the same row', () => {
    const s = sample('a', 1.5);
    const live = new LiveModel(4);
    live.add(s);
    const { cols } = telemetryColumns({ session_id: 'a', samples: [s] });
    for (let c = 0; c < COLUMNS; c++) {
      const stored = cols[c]?.[0];
      // No value is `null` on the session page and NaN in the live ring: no point either way.
      if (stored === null || stored === undefined) expect(live.ring.last(c)).toBeNaN();
      else expect(live.ring.last(c)).toBeCloseTo(stored);
    }
  });
});

describe('telemetryColumns', () => {
  it('converts stored telemetry with its nulls and phases', () => {
    const { cols, markers } = telemetryColumns({
      session_id: 'a',
      samples: [
        {
          t_s: 1,
          phase: 'plugging_in',
          force_n: [1, null, -3],
          torque_nm: [0, 0, 0],
          theta_x_rad: Math.PI,
          theta_y_rad: null,
          yaw_rad: 0,
          true_theta_x_rad: Math.PI / 2,
          true_theta_y_rad: null,
          true_yaw_rad: null,
          depth_m: 0.002,
          twist_linear_m_s: [0, 0, 0.001],
          twist_angular_rad_s: [0, 0, Math.PI],
        },
        {
          t_s: 4,
          phase: 'plugging_out',
          force_n: [0, 0, 5],
          torque_nm: [0, 0, 0],
          theta_x_rad: 0,
          theta_y_rad: 0,
          yaw_rad: 0,
          true_theta_x_rad: null,
          true_theta_y_rad: null,
          true_yaw_rad: null,
          depth_m: 0.03,
          twist_linear_m_s: [0, 0, -0.002],
          twist_angular_rad_s: [0, 0, 0],
        },
      ],
    });
    expect(cols[COL.t]).toEqual([1, 4]);
    expect(cols[COL.fy]).toEqual([null, 0]);
    expect(cols[COL.thx]?.[0]).toBeCloseTo(180);
    expect(cols[COL.thy]?.[0]).toBeNull();
    expect(cols[COL.depth]?.[1]).toBeCloseTo(30);
    expect(cols[COL.vz]?.[1]).toBeCloseTo(-2);
    expect(cols[COL.wz]?.[0]).toBeCloseTo(180);
    expect(cols[COL.trueThx]?.[0]).toBeCloseTo(90);
    expect(cols[COL.trueThx]?.[1]).toBeNull();
    expect(markers).toEqual([
      { t: 1, phase: 'plugging_in', gapFrom: null },
      { t: 4, phase: 'plugging_out', gapFrom: 1 },
    ]);
  });
});
