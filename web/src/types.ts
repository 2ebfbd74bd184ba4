// The API's JSON, as the dashboard reads it (SI, unit-suffixed names: see the service's
// `server/api/dto.rs`). Only what the dashboard uses is typed.

export const SESSION_STATES = [
  'queued',
  'preparing',
  'approaching',
  'plugging_in',
  'charging',
  'plugging_out',
  'retracting',
  'completed',
  'failed',
  'aborted',
  'interrupted',
] as const;
export type SessionState = (typeof SESSION_STATES)[number];

export const TERMINAL_STATES: ReadonlySet<SessionState> = new Set([
  'completed',
  'failed',
  'aborted',
  'interrupted',
]);

export function isSessionState(s: unknown): s is SessionState {
  return typeof s === 'string' && (SESSION_STATES as readonly string[]).includes(s);
}

export interface Pose {
  position_m: [number, number, number];
  rpy_rad: [number, number, number];
}

/** The control pilot's state (IEC 61851-1). */
export const CP_STATES = ['A', 'B', 'C', 'D', 'E', 'F'] as const;
export type CpState = (typeof CP_STATES)[number];

export function isCpState(s: unknown): s is CpState {
  return typeof s === 'string' && (CP_STATES as readonly string[]).includes(s);
}

/** The EVSE (charge controller) as the station sees it. */
export interface EvseHealth {
  /** Its polls are fresh. */
  connected: boolean;
  cp_state: CpState | null;
  /** It offers a current (PWM on). */
  pwm: boolean;
  /** Active power (W); `null` while its meter does not answer. */
  power_w: number | null;
}

export interface StationStatus {
  healthy: boolean;
  problem: string | null;
  robot: {
    connected: boolean;
    robot_mode: string;
    safety_mode: string;
    program_running: boolean;
  } | null;
  ft: { streaming: boolean; rate_hz: number; age_ms: number | null } | null;
  /** `null` until the EVSE has connected once (absent from an older service). */
  evse?: EvseHealth | null;
  parameter_set: { id: number; name: string } | null;
  /** `session_id` is `null` when it is another app's session (an app key sees only that the station is busy). */
  current: { session_id: string | null; state: SessionState } | null;
  queued: number;
  /** An interrupted session locks the station (absent from an older service: then `locked_by` says). */
  locked?: boolean;
  /** The locking session; `null` when unlocked or when it is another app's. */
  locked_by: string | null;
  /** `false` while the station's OCPP central system has made it inoperative (absent from an older service). */
  in_service?: boolean;
}

export interface Station {
  id: string;
  simulated: boolean;
  controller: string;
  control_rate_hz: number;
  queue_capacity: number;
  limits: { max_force_n: number; max_torque_nm: number; move_timeout_s: number; max_charge_s: number };
  status: StationStatus;
  bay?: { socket_pose: Pose };
}

export interface SessionEvent {
  seq: number;
  at: string;
  at_ms: number;
  from: SessionState | null;
  to: SessionState;
  detail: string | null;
  /** Only on a control-pilot change while charging (`from` and `to` both `charging`). */
  cp_state?: CpState;
}

/** The simulated car, as stored. */
export interface CarOut {
  battery_kwh: number;
  /** State of charge on arrival (%). */
  soc_pct: number;
  max_power_kw: number;
  phases: number;
  /** Above this state of charge (%) the car's charger tapers. */
  taper_from_soc_pct: number;
}

/** A simulated session's scenario, every field filled in. */
export interface ScenarioOut {
  angle_x_deg: number;
  angle_y_deg: number;
  yaw_deg: number;
  offset_mm: [number, number];
  seed: number;
  /** Absent only on a session stored before the EVSE charged for real. */
  car?: CarOut;
}

/** Where a session's charge ends: exactly one of the two. */
export type ChargeTarget = { energy_wh: number } | { soc_pct: number };

export const CHARGE_ENDINGS = ['target_reached', 'car_full', 'stopped', 'max_duration', 'fault'] as const;
export type ChargeEnded = (typeof CHARGE_ENDINGS)[number];

/** What a charge did: the result's `charging`. */
export interface ChargingResult {
  energy_wh: number;
  duration_s: number;
  soc_start_pct: number | null;
  soc_end_pct: number | null;
  ended: ChargeEnded;
  /** `reason`: cp_short, evse_fault, meter_lost, plug_lost, car_never_asked, evse_link_lost, evse_refused. */
  fault: { reason: string; detail: string } | null;
  target: ChargeTarget | null;
}

export interface SessionResult extends Record<string, unknown> {
  /** `null`: stopped before charging began; absent on an older session. */
  charging?: ChargingResult | null;
}

export interface SessionLinks {
  self: string;
  telemetry: string;
  charging: string;
  stop: string;
  live: string;
}

export interface Session {
  id: string;
  station_id: string;
  vehicle_id: string;
  state: SessionState;
  created_at: string;
  created_at_ms: number;
  updated_at: string;
  updated_at_ms: number;
  scenario: ScenarioOut | null;
  target?: ChargeTarget | null;
  history?: SessionEvent[];
  result: SessionResult | null;
  failure: { reason: string; detail: string } | null;
  links?: SessionLinks;
}

export interface SessionList {
  sessions: Session[];
  limit: number;
  offset: number;
}

/**
 * One control cycle, in the one shape the server gives it everywhere: the live stream
 * (beside its session's id), the telemetry JSON, the OpenAPI schema (`TelemetrySample`).
 * SI units; a value the sensor did not give is `null`.
 */
export interface TelemetrySample {
  t_s: number;
  phase: SessionState;
  force_n: [number | null, number | null, number | null];
  torque_nm: [number | null, number | null, number | null];
  theta_x_rad: number | null;
  theta_y_rad: number | null;
  yaw_rad: number | null;
  /** Against the true socket: known only on a simulated station, `null` elsewhere. */
  true_theta_x_rad: number | null;
  true_theta_y_rad: number | null;
  true_yaw_rad: number | null;
  depth_m: number | null;
  twist_linear_m_s: [number | null, number | null, number | null];
  twist_angular_rad_s: [number | null, number | null, number | null];
}

export interface TelemetryDoc {
  session_id: string;
  samples: TelemetrySample[];
}

/** One EVSE poll while charging (`GET /api/v1/sessions/{id}/charging`). */
export interface ChargingSample {
  /** Since charging began (s). */
  t_s: number;
  cp_state: CpState;
  /** The EVSE offers a current (PWM on). */
  pwm: boolean;
  power_w: number | null;
  /** Delivered so far (Wh). */
  energy_wh: number | null;
  /** L1–L3 (A). */
  current_a: [number | null, number | null, number | null] | null;
  soc_pct: number | null;
}

export interface ChargingDoc {
  session_id: string;
  samples: ChargingSample[];
}

export interface Axis {
  k: number;
  d: number;
  m: number;
}

export interface ParamsReport {
  rot_x: Axis;
  rot_y: Axis;
  z: Axis;
  f_ref_n: number;
  omega_n_rad_s: number;
  zeta: number;
  settle_time_s: number;
}

export interface ParameterSet {
  id: number;
  name: string;
  provenance: 'paper' | 'calibration' | 'operator';
  created_at: string;
  active: boolean;
  config: { params?: { f_ref_n?: number } } & Record<string, unknown>;
}

export interface ControllerParams {
  active_id: number | null;
  sets: ParameterSet[];
  paper_default: { config: ParameterSet['config']; params: ParamsReport };
}

export interface CalibrationResult {
  parameter_set: ParameterSet;
  derived: ParamsReport;
  paper: ParamsReport;
  true_settle_time_s: number;
}

/** RFC 9457 problem details. */
export interface Problem {
  type?: string;
  title?: string;
  status?: number;
  detail?: string;
  field?: string;
}
