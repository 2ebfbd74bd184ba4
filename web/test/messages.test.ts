import { describe, expect, it } from 'vitest';
import { parseLiveMessage } from '../src/messages';

// As the service sends them (server/api/live.rs).
const SAMPLE = {
  type: 'sample',
  session_id: '3f2a9c0d5b7e41a6b8c9d0e1f2a3b4c5',
  t_s: 12.504,
  phase: 'plugging_in',
  force_n: [0.5, -1.25, -20.1],
  torque_nm: [0.01, 0.02, 0.0],
  theta_x_rad: 0.0698,
  theta_y_rad: -0.0524,
  yaw_rad: 0,
  true_theta_x_rad: 0.0612,
  true_theta_y_rad: -0.05,
  true_yaw_rad: 0.001,
  depth_m: 0.0121,
  twist_linear_m_s: [0, 0, 0.004],
  twist_angular_rad_s: [0.01, -0.01, 0],
};
const STATUS = {
  healthy: true,
  problem: null,
  robot: { connected: true, robot_mode: 'running', safety_mode: 'normal', program_running: true },
  ft: { streaming: true, rate_hz: 100, age_ms: 3.2 },
  parameter_set: null,
  current: null,
  queued: 0,
  locked_by: null,
};

describe('parseLiveMessage', () => {
  it('reads a sample', () => {
    const r = parseLiveMessage(JSON.stringify(SAMPLE));
    expect(r).toEqual({ ok: true, message: SAMPLE });
    // A real station does not know the true socket: `null`, kept as such.
    const real = { ...SAMPLE, true_theta_x_rad: null, true_theta_y_rad: null, true_yaw_rad: null };
    expect(parseLiveMessage(JSON.stringify(real))).toEqual({ ok: true, message: real });
  });

  it('reads the snapshot, a state change, a station status and lagged', () => {
    const snap = parseLiveMessage(JSON.stringify({ type: 'state', snapshot: true, station: STATUS, session: null }));
    expect(snap).toEqual({ ok: true, message: { type: 'snapshot', station: STATUS, session: null } });
    const change = parseLiveMessage(
      JSON.stringify({ type: 'state', session_id: 'abc', from: 'charging', to: 'aborted', reason: 'emergency_stop', detail: 'e-stop' }),
    );
    expect(change).toEqual({
      ok: true,
      message: { type: 'state', session_id: 'abc', from: 'charging', to: 'aborted', reason: 'emergency_stop', detail: 'e-stop' },
    });
    const created = parseLiveMessage(JSON.stringify({ type: 'state', session_id: 'abc', from: null, to: 'queued' }));
    expect(created.ok && created.message.type === 'state' && created.message.from).toBe(null);
    expect(parseLiveMessage(JSON.stringify({ type: 'station', ...STATUS }))).toEqual({
      ok: true,
      message: { type: 'station', status: STATUS },
    });
    expect(parseLiveMessage('{"type":"lagged","missed":12}')).toEqual({ ok: true, message: { type: 'lagged', missed: 12 } });
  });

  it('refuses what it cannot use, saying what', () => {
    const cases: [unknown, string][] = [
      ['{', 'not JSON'],
      [[1, 2], 'not an object'],
      [{ type: 'hello' }, 'unknown type'],
      [{ ...SAMPLE, phase: 'flying' }, 'phase'],
      [{ ...SAMPLE, force_n: [1, 2] }, 'force_n'],
      [{ ...SAMPLE, twist_angular_rad_s: [0, 0, null] }, 'twist_angular_rad_s'],
      [{ ...SAMPLE, twist_linear_m_s: [0, 0] }, 'twist_linear_m_s'],
      [{ ...SAMPLE, depth_m: 'deep' }, 'depth_m'],
      [{ ...SAMPLE, t_s: null }, 't_s'],
      [{ ...SAMPLE, true_theta_y_rad: 'level' }, 'true_theta_x_rad, true_theta_y_rad or true_yaw_rad'],
      [{ ...SAMPLE, true_yaw_rad: undefined }, 'true_yaw_rad'],
      [{ type: 'state', session_id: 'x', to: 'nowhere' }, 'state'],
      [{ type: 'state', snapshot: true, station: {} }, 'snapshot'],
      [{ type: 'lagged', missed: 'many' }, 'lagged'],
    ];
    for (const [input, why] of cases) {
      const r = parseLiveMessage(typeof input === 'string' ? input : JSON.stringify(input));
      expect(r.ok, JSON.stringify(input)).toBe(false);
      if (!r.ok) expect(r.error).toContain(why);
    }
  });
});
