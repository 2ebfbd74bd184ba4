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
  locked: false,
  locked_by: null,
};

// An EVSE poll while charging, as the service sends it (`LiveCharging`).
const CHARGING = {
  type: 'charging',
  session_id: '3f2a9c0d5b7e41a6b8c9d0e1f2a3b4c5',
  t_s: 1.3,
  cp_state: 'C',
  pwm: true,
  power_w: 11000.0,
  energy_wh: 1,
  current_a: [15.9, 15.9, 15.9],
  soc_pct: 52.1,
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

  it('reads an EVSE poll while charging', () => {
    expect(parseLiveMessage(JSON.stringify(CHARGING))).toEqual({ ok: true, message: CHARGING });
    // The meter not answering, a real car that does not tell its state of charge: kept,
    // as nulls, for the operator to see.
    const blind = { ...CHARGING, cp_state: 'B', pwm: false, power_w: null, energy_wh: null, current_a: null, soc_pct: null };
    expect(parseLiveMessage(JSON.stringify(blind))).toEqual({ ok: true, message: blind });
    const onePhase = { ...CHARGING, current_a: [16, null, 0] };
    expect(parseLiveMessage(JSON.stringify(onePhase))).toEqual({ ok: true, message: onePhase });
    // Fields it does not know are left out, not passed on.
    const more = parseLiveMessage(JSON.stringify({ ...CHARGING, voltage_v: [230, 230, 230] }));
    expect(more).toEqual({ ok: true, message: CHARGING });
  });

  it('refuses a malformed EVSE poll, saying what, and never throws', () => {
    const cases: [unknown, string][] = [
      [{ ...CHARGING, session_id: 7 }, 'charging: session_id'],
      [{ ...CHARGING, t_s: 'soon' }, 'charging: t_s'],
      [{ ...CHARGING, t_s: null }, 'charging: t_s'],
      [{ ...CHARGING, cp_state: 'G' }, 'charging: cp_state'],
      [{ ...CHARGING, cp_state: 'c' }, 'charging: cp_state'],
      [{ ...CHARGING, cp_state: null }, 'charging: cp_state'],
      [{ ...CHARGING, pwm: 'on' }, 'charging: pwm'],
      [{ ...CHARGING, power_w: '11 kW' }, 'charging: power_w'],
      [{ ...CHARGING, power_w: undefined }, 'charging: power_w'],
      [{ ...CHARGING, energy_wh: [1] }, 'charging: energy_wh'],
      [{ ...CHARGING, soc_pct: {} }, 'charging: soc_pct'],
      [{ ...CHARGING, current_a: [16, 16] }, 'charging: current_a'],
      [{ ...CHARGING, current_a: [16, 16, 'x'] }, 'charging: current_a'],
      [{ ...CHARGING, current_a: 16 }, 'charging: current_a'],
      [{ ...CHARGING, current_a: undefined }, 'charging: current_a'],
    ];
    for (const [input, why] of cases) {
      let r: ReturnType<typeof parseLiveMessage> | undefined;
      expect(() => {
        r = parseLiveMessage(JSON.stringify(input));
      }, JSON.stringify(input)).not.toThrow();
      expect(r?.ok, JSON.stringify(input)).toBe(false);
      if (r && !r.ok) expect(r.error).toBe(why);
    }
    // Not JSON numbers at all (NaN, Infinity are not JSON): a frame that is not JSON.
    expect(parseLiveMessage('{"type":"charging","t_s":NaN}')).toEqual({ ok: false, error: 'not JSON' });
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
