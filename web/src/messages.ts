// The live stream's messages (`server/api/live.rs`), parsed defensively: a frame that
// does not have the expected shape is reported and skipped, never allowed to throw
// inside the plot loop.
import {
  isCpState,
  isSessionState,
  type ChargingSample,
  type Session,
  type SessionState,
  type StationStatus,
  type TelemetrySample,
} from './types';

/** One control cycle, live: the telemetry sample beside its session's id. */
export interface SampleMessage extends TelemetrySample {
  type: 'sample';
  session_id: string;
}

type Triple = [number, number, number];

/** One EVSE poll while a session charges (about ten a second), beside its session's id. */
export interface ChargingMessage extends ChargingSample {
  type: 'charging';
  session_id: string;
}

export interface SnapshotMessage {
  type: 'snapshot';
  station: StationStatus;
  session: Session | null;
}

export interface StateChangeMessage {
  type: 'state';
  session_id: string;
  from: SessionState | null;
  to: SessionState;
  reason: string | null;
  detail: string | null;
}

export interface StationMessage {
  type: 'station';
  status: StationStatus;
}

export interface LaggedMessage {
  type: 'lagged';
  missed: number;
}

export type LiveMessage =
  | SampleMessage
  | ChargingMessage
  | SnapshotMessage
  | StateChangeMessage
  | StationMessage
  | LaggedMessage;

export type ParseResult = { ok: true; message: LiveMessage } | { ok: false; error: string };

type Obj = Record<string, unknown>;

function isObj(v: unknown): v is Obj {
  return typeof v === 'object' && v !== null && !Array.isArray(v);
}

function isFiniteNumber(v: unknown): v is number {
  return typeof v === 'number' && Number.isFinite(v);
}

function numbers<N extends number>(v: unknown, n: N): number[] | null {
  if (!Array.isArray(v) || v.length !== n || !v.every(isFiniteNumber)) return null;
  return v as number[];
}

function optString(v: unknown): string | null {
  return typeof v === 'string' ? v : null;
}

function fail(error: string): ParseResult {
  return { ok: false, error };
}

// The live plots take finite numbers only: a sample with a `null` (a value the sensor did
// not give) is reported and skipped here, while the stored telemetry keeps the gap.
function parseSample(m: Obj): ParseResult {
  const force = numbers(m.force_n, 3);
  const torque = numbers(m.torque_nm, 3);
  const linear = numbers(m.twist_linear_m_s, 3);
  const angular = numbers(m.twist_angular_rad_s, 3);
  if (typeof m.session_id !== 'string') return fail('sample: session_id');
  if (!isSessionState(m.phase)) return fail('sample: phase');
  if (!force || !torque) return fail('sample: force_n or torque_nm');
  if (!linear || !angular) return fail('sample: twist_linear_m_s or twist_angular_rad_s');
  for (const k of ['t_s', 'theta_x_rad', 'theta_y_rad', 'yaw_rad', 'depth_m'] as const) {
    if (!isFiniteNumber(m[k])) return fail(`sample: ${k}`);
  }
  // The true angles are `null` where the station does not know the true socket.
  const truth = (k: 'true_theta_x_rad' | 'true_theta_y_rad' | 'true_yaw_rad') =>
    isFiniteNumber(m[k]) ? m[k] : m[k] === null ? null : undefined;
  const [tx, ty, tyaw] = [truth('true_theta_x_rad'), truth('true_theta_y_rad'), truth('true_yaw_rad')];
  if (tx === undefined || ty === undefined || tyaw === undefined) {
    return fail('sample: true_theta_x_rad, true_theta_y_rad or true_yaw_rad');
  }
  return {
    ok: true,
    message: {
      type: 'sample',
      session_id: m.session_id,
      t_s: m.t_s as number,
      phase: m.phase,
      force_n: force as Triple,
      torque_nm: torque as Triple,
      theta_x_rad: m.theta_x_rad as number,
      theta_y_rad: m.theta_y_rad as number,
      yaw_rad: m.yaw_rad as number,
      true_theta_x_rad: tx,
      true_theta_y_rad: ty,
      true_yaw_rad: tyaw,
      depth_m: m.depth_m as number,
      twist_linear_m_s: linear as Triple,
      twist_angular_rad_s: angular as Triple,
    },
  };
}

/** A finite number, `null` for null, `undefined` for anything else (a bad frame). */
function nullableNumber(v: unknown): number | null | undefined {
  return isFiniteNumber(v) ? v : v === null ? null : undefined;
}

// Unlike a sample, a poll with a `null` (the meter not answering) is kept: it is what
// the operator must see.
function parseCharging(m: Obj): ParseResult {
  if (typeof m.session_id !== 'string') return fail('charging: session_id');
  if (!isFiniteNumber(m.t_s)) return fail('charging: t_s');
  if (!isCpState(m.cp_state)) return fail('charging: cp_state');
  if (typeof m.pwm !== 'boolean') return fail('charging: pwm');
  const power = nullableNumber(m.power_w);
  if (power === undefined) return fail('charging: power_w');
  const energy = nullableNumber(m.energy_wh);
  if (energy === undefined) return fail('charging: energy_wh');
  const soc = nullableNumber(m.soc_pct);
  if (soc === undefined) return fail('charging: soc_pct');
  let current: ChargingSample['current_a'] = null;
  if (m.current_a !== null) {
    const c = Array.isArray(m.current_a) && m.current_a.length === 3 ? m.current_a.map(nullableNumber) : null;
    if (!c || c.includes(undefined)) return fail('charging: current_a');
    current = c as [number | null, number | null, number | null];
  }
  return {
    ok: true,
    message: {
      type: 'charging',
      session_id: m.session_id,
      t_s: m.t_s,
      cp_state: m.cp_state,
      pwm: m.pwm,
      power_w: power,
      energy_wh: energy,
      current_a: current,
      soc_pct: soc,
    },
  };
}

function isStatus(v: unknown): v is StationStatus {
  return isObj(v) && typeof v.healthy === 'boolean' && typeof v.queued === 'number';
}

/** One text frame of the live stream. */
export function parseLiveMessage(text: string): ParseResult {
  let m: unknown;
  try {
    m = JSON.parse(text);
  } catch {
    return fail('not JSON');
  }
  if (!isObj(m)) return fail('not an object');
  switch (m.type) {
    case 'sample':
      return parseSample(m);
    case 'charging':
      return parseCharging(m);
    case 'state':
      if (m.snapshot === true) {
        if (!isStatus(m.station)) return fail('snapshot: station');
        const session = isObj(m.session) && typeof m.session.id === 'string' ? (m.session as unknown as Session) : null;
        return { ok: true, message: { type: 'snapshot', station: m.station, session } };
      }
      if (typeof m.session_id !== 'string' || !isSessionState(m.to)) return fail('state: session_id or to');
      return {
        ok: true,
        message: {
          type: 'state',
          session_id: m.session_id,
          from: isSessionState(m.from) ? m.from : null,
          to: m.to,
          reason: optString(m.reason),
          detail: optString(m.detail),
        },
      };
    case 'station': {
      const { type: _type, ...status } = m;
      if (!isStatus(status)) return fail('station: status');
      return { ok: true, message: { type: 'station', status } };
    }
    case 'lagged':
      if (!isFiniteNumber(m.missed)) return fail('lagged: missed');
      return { ok: true, message: { type: 'lagged', missed: m.missed } };
    default:
      return fail(`unknown type ${JSON.stringify(m.type)}`);
  }
}
