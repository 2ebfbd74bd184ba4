import { describe, expect, it } from 'vitest';
import { CAR_PROFILES, sessionBody, type StartFormValues } from '../src/startform';
import type { Pose } from '../src/types';

const POSE: Pose = { position_m: [0.4, -0.2, 0.3], rpy_rad: [0, 0, 1.57] };

/** The form as it opens (web/src/views/live.ts), with the car fields' defaults. */
const DEFAULTS: StartFormValues = {
  vehicle_id: 'sim-car',
  angle_x_deg: '4',
  angle_y_deg: '4',
  yaw_deg: '0',
  offset_x_mm: '0',
  offset_y_mm: '0',
  seed: '1',
  car: 'demo',
  soc_pct: '50',
  target_energy_wh: '',
};

describe('sessionBody', () => {
  it('builds the request of the form as it opens: the demo car at 50 %, no target', () => {
    const body = sessionBody('sim-1', POSE, DEFAULTS);
    expect(body).toEqual({
      station_id: 'sim-1',
      vehicle_id: 'sim-car',
      socket_pose: POSE,
      scenario: {
        angle_x_deg: 4,
        angle_y_deg: 4,
        yaw_deg: 0,
        offset_mm: [0, 0],
        seed: 1,
        car: { profile: 'demo', soc_pct: 50 },
      },
    });
    // No target at all (not `null`, not 0): the car charges until it is full.
    expect('target' in body).toBe(false);
    // The charging time is gone from the API: sending it would be a 422.
    expect(JSON.stringify(body)).not.toContain('charge_s');
  });

  it('sends an energy target only when one is filled in', () => {
    const body = sessionBody('sim-1', POSE, { ...DEFAULTS, car: 'compact', soc_pct: '20', target_energy_wh: ' 1500 ' });
    expect(body.scenario.car).toEqual({ profile: 'compact', soc_pct: 20 });
    expect(body.target).toEqual({ energy_wh: 1500 });
    expect(sessionBody('sim-1', POSE, { ...DEFAULTS, target_energy_wh: '   ' }).target).toBeUndefined();
    expect(sessionBody('sim-1', POSE, { ...DEFAULTS, target_energy_wh: undefined }).target).toBeUndefined();
  });

  it('reads the numbers: errors, offsets, a whole seed', () => {
    const body = sessionBody('sim-1', POSE, {
      ...DEFAULTS,
      angle_x_deg: '-2.5',
      angle_y_deg: '1e0',
      yaw_deg: '3',
      offset_x_mm: '1.5',
      offset_y_mm: '-2',
      seed: '42.9',
      soc_pct: '0',
    });
    expect(body.scenario).toMatchObject({ angle_x_deg: -2.5, angle_y_deg: 1, yaw_deg: 3, offset_mm: [1.5, -2], seed: 42 });
    expect(body.scenario.car.soc_pct).toBe(0);
  });

  it('knows every profile the service names, and the demo car when none is chosen', () => {
    expect(CAR_PROFILES.map((p) => p.name)).toEqual(['demo', 'compact', 'city', 'large']);
    for (const p of CAR_PROFILES) expect(sessionBody('s', POSE, { ...DEFAULTS, car: p.name }).scenario.car.profile).toBe(p.name);
    expect(sessionBody('s', POSE, { ...DEFAULTS, car: undefined }).scenario.car.profile).toBe('demo');
  });

  it('says which field is wrong rather than sending a NaN', () => {
    expect(() => sessionBody('s', POSE, { ...DEFAULTS, target_energy_wh: 'lots' })).toThrow('Energy target');
    expect(() => sessionBody('s', POSE, { ...DEFAULTS, soc_pct: '' })).toThrow('State of charge on arrival');
    expect(() => sessionBody('s', POSE, { ...DEFAULTS, angle_x_deg: 'x' })).toThrow('θx error');
    expect(() => sessionBody('s', POSE, { ...DEFAULTS, car: 'truck' })).toThrow('Car: truck');
  });
});
