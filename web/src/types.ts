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
  parameter_set: { id: number; name: string } | null;
  current: { session_id: string; state: SessionState } | null;
  queued: number;
  locked_by: string | null;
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
  scenario: Record<string, unknown> | null;
  history?: SessionEvent[];
  result: Record<string, unknown> | null;
  failure: { reason: string; detail: string } | null;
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
