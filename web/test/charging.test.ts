import { describe, expect, it } from 'vitest';
import { carText, chargingColumns, cpText, evseText, kwText, targetText, whText } from '../src/charging';
import type { ChargingSample } from '../src/types';

function poll(t: number, over: Partial<ChargingSample> = {}): ChargingSample {
  return { t_s: t, cp_state: 'C', pwm: true, power_w: 11000, energy_wh: 1, current_a: [15.9, 15.9, 15.9], soc_pct: 52, ...over };
}

describe('charging for people', () => {
  it('names the control pilot states', () => {
    expect(cpText('A')).toBe('CP A (no car)');
    expect(cpText('B')).toBe('CP B (car connected)');
    expect(cpText('C')).toBe('CP C (charging)');
    expect(cpText('F')).toBe('CP F (EVSE fault)');
    expect(cpText(null)).toBe('–');
  });

  it('writes power, energy, the EVSE line, the car and the target', () => {
    expect(kwText(11000)).toBe('11.00 kW');
    expect(kwText(null)).toBe('–');
    expect(whText(1)).toBe('1 Wh');
    expect(whText(25_000)).toBe('25.0 kWh');
    expect(whText(null)).toBe('–');
    expect(evseText(null)).toBe('not connected');
    expect(evseText({ connected: true, cp_state: 'B', pwm: false, power_w: 0 })).toBe('CP B (car connected), 0.00 kW');
    expect(evseText({ connected: false, cp_state: 'C', pwm: true, power_w: null })).toMatch(/^not answering/);
    expect(carText({ battery_kwh: 0.01, soc_pct: 50, max_power_kw: 11, phases: 3, taper_from_soc_pct: 80 })).toBe(
      '10 Wh battery, 11.0 kW charger, 3 phases, 50 % on arrival',
    );
    expect(carText({ battery_kwh: 22, soc_pct: 20, max_power_kw: 3.7, phases: 1, taper_from_soc_pct: 80 })).toBe(
      '22.0 kWh battery, 3.7 kW charger, 1 phase, 20 % on arrival',
    );
    expect(targetText({ energy_wh: 10 })).toBe('10 Wh into the car');
    expect(targetText({ soc_pct: 80 })).toBe('80 % state of charge');
    expect(targetText(null)).toMatch(/^none/);
  });

  it('turns a stored charge into plot columns: kW, Wh, gaps as nulls, time in order', () => {
    const [t, kw, wh, soc] = chargingColumns({
      session_id: 'x',
      samples: [poll(0, { cp_state: 'B', pwm: false, power_w: 0, energy_wh: 0 }), poll(0.1), poll(0.2, { power_w: null, energy_wh: null, soc_pct: null }), poll(0.15), poll(0.3, { energy_wh: 2 })],
    });
    expect(t).toEqual([0, 0.1, 0.2, 0.3]);
    expect(kw).toEqual([0, 11, null, 11]);
    expect(wh).toEqual([0, 1, null, 2]);
    expect(soc).toEqual([52, 52, null, 52]);
    expect(chargingColumns({ session_id: 'x', samples: [] })).toEqual([[], [], [], []]);
  });
});
