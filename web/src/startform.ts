// The body of `POST /api/v1/sessions` from the simulated-session form's values, apart
// from the DOM so the tests can check it.
import type { ChargeTarget, Pose } from './types';

/** The simulated cars the service knows by name (each at 50 % unless told). */
export const CAR_PROFILES = [
  { name: 'demo', label: 'demo: 10 Wh, 11 kW, 3 phases (full in seconds)' },
  { name: 'compact', label: 'compact: 40 kWh, 11 kW, 3 phases' },
  { name: 'city', label: 'city: 22 kWh, 3.7 kW, 1 phase' },
  { name: 'large', label: 'large: 77 kWh, 11 kW, 3 phases' },
] as const;
export type CarProfile = (typeof CAR_PROFILES)[number]['name'];

/** The form's fields by name, as FormData gives them. */
export type StartFormValues = Partial<Record<
  | 'vehicle_id'
  | 'angle_x_deg'
  | 'angle_y_deg'
  | 'yaw_deg'
  | 'offset_x_mm'
  | 'offset_y_mm'
  | 'seed'
  | 'car'
  | 'soc_pct'
  | 'target_energy_wh',
  string
>>;

export interface CreateSessionBody {
  station_id: string;
  vehicle_id: string;
  socket_pose: Pose;
  scenario: {
    angle_x_deg: number;
    angle_y_deg: number;
    yaw_deg: number;
    offset_mm: [number, number];
    seed: number;
    car: { profile: string; soc_pct: number };
  };
  target?: ChargeTarget;
}

/** A field's number; the browser's own checks (type=number, min, max) come first. */
function number(values: StartFormValues, k: keyof StartFormValues, label: string): number {
  const s = (values[k] ?? '').trim();
  const v = Number(s);
  if (s === '' || !Number.isFinite(v)) throw new Error(`${label}: a number is needed`);
  return v;
}

/**
 * The request: the scenario's errors and car, and an energy target only when one was
 * given (left empty, the car charges until it is full). Throws an Error saying which
 * field is not a number.
 */
export function sessionBody(stationId: string, socketPose: Pose, values: StartFormValues): CreateSessionBody {
  const known = CAR_PROFILES.map((p) => p.name as string);
  const car = (values.car ?? '').trim() || 'demo';
  if (!known.includes(car)) throw new Error(`Car: ${car} is not one of ${known.join(', ')}`);
  const body: CreateSessionBody = {
    station_id: stationId,
    vehicle_id: values.vehicle_id ?? '',
    socket_pose: socketPose,
    scenario: {
      angle_x_deg: number(values, 'angle_x_deg', 'θx error'),
      angle_y_deg: number(values, 'angle_y_deg', 'θy error'),
      yaw_deg: number(values, 'yaw_deg', 'Yaw error'),
      offset_mm: [number(values, 'offset_x_mm', 'Offset x'), number(values, 'offset_y_mm', 'Offset y')],
      seed: Math.trunc(number(values, 'seed', 'Noise seed')),
      car: { profile: car, soc_pct: number(values, 'soc_pct', 'State of charge on arrival') },
    },
  };
  if ((values.target_energy_wh ?? '').trim() !== '') {
    body.target = { energy_wh: number(values, 'target_energy_wh', 'Energy target') };
  }
  return body;
}

/** FormData as [`StartFormValues`] (files, which the form has none of, are left out). */
export function formValues(f: FormData): StartFormValues {
  const out: Record<string, string> = {};
  for (const [k, v] of f.entries()) if (typeof v === 'string') out[k] = v;
  return out as StartFormValues;
}
