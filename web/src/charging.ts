// Charging for people: the control pilot's states in words, power in kW, the car and the
// target of a session, and a stored charge as plot columns. Apart from the DOM, so the
// tests can run it in node.
import type { CarOut, ChargeTarget, ChargingDoc, CpState, EvseHealth } from './types';
import { fmt } from './units';

/** What each control-pilot state means (IEC 61851-1). */
export const CP_MEANING: Record<CpState, string> = {
  A: 'no car',
  B: 'car connected',
  C: 'charging',
  D: 'charging, ventilated',
  E: 'no pilot',
  F: 'EVSE fault',
};

/** `CP C (charging)`; a dash when unknown. */
export function cpText(cp: CpState | null | undefined): string {
  return cp ? `CP ${cp} (${CP_MEANING[cp] ?? 'unknown'})` : '–';
}

/** Watts as kilowatts for a table: `11.00 kW`, or a dash when the meter gave nothing. */
export function kwText(w: number | null | undefined): string {
  return typeof w === 'number' && Number.isFinite(w) ? `${fmt(w / 1000, 2)} kW` : '–';
}

/** Watt-hours: `1 Wh`, `12.3 kWh` above 10 kWh; a dash when unknown. */
export function whText(wh: number | null | undefined): string {
  if (typeof wh !== 'number' || !Number.isFinite(wh)) return '–';
  return Math.abs(wh) >= 10_000 ? `${fmt(wh / 1000, 1)} kWh` : `${Number.isInteger(wh) ? wh : fmt(wh, 1)} Wh`;
}

export function pctText(p: number | null | undefined): string {
  return typeof p === 'number' && Number.isFinite(p) ? `${fmt(p, 1)} %` : '–';
}

/** The station card's EVSE line: `CP B (car connected), 0.00 kW`, or why there is none. */
export function evseText(e: EvseHealth | null | undefined): string {
  if (!e) return 'not connected';
  const what = `${cpText(e.cp_state)}, ${kwText(e.power_w)}${e.pwm ? ', offering current' : ''}`;
  return e.connected ? what : `not answering (last: ${what})`;
}

/** A battery's size: below 1 kWh in Wh (the `demo` car's 10 Wh). */
function batteryText(kwh: number): string {
  return kwh < 1 ? `${fmt(kwh * 1000, 0)} Wh` : `${fmt(kwh, 1)} kWh`;
}

export function carText(car: CarOut): string {
  return `${batteryText(car.battery_kwh)} battery, ${fmt(car.max_power_kw, 1)} kW charger, ${car.phases} phase${
    car.phases === 1 ? '' : 's'
  }, ${fmt(car.soc_pct, 0)} % on arrival`;
}

export function targetText(t: ChargeTarget | null | undefined): string {
  if (t && 'energy_wh' in t && typeof t.energy_wh === 'number') return `${whText(t.energy_wh)} into the car`;
  if (t && 'soc_pct' in t && typeof t.soc_pct === 'number') return `${fmt(t.soc_pct, 0)} % state of charge`;
  return 'none: until the car is full (or the station’s longest charge)';
}

/** How a charge ended, in words. */
export const ENDED_TEXT: Record<string, string> = {
  target_reached: 'the target was reached',
  car_full: 'the car stopped asking (full)',
  stopped: 'stopped',
  max_duration: 'the station’s longest charge',
  fault: 'a fault',
};

/** Plot columns of a stored charge: time (s), power (kW), energy (Wh), state of charge (%). */
export function chargingColumns(doc: ChargingDoc): [number[], (number | null)[], (number | null)[], (number | null)[]] {
  const t: number[] = [];
  const kw: (number | null)[] = [];
  const wh: (number | null)[] = [];
  const soc: (number | null)[] = [];
  for (const s of doc.samples) {
    if (!Number.isFinite(s.t_s)) continue;
    // uPlot needs time in order: a sample out of order is left out.
    const last = t.at(-1);
    if (last !== undefined && s.t_s < last) continue;
    t.push(s.t_s);
    kw.push(typeof s.power_w === 'number' ? s.power_w / 1000 : null);
    wh.push(typeof s.energy_wh === 'number' ? s.energy_wh : null);
    soc.push(typeof s.soc_pct === 'number' ? s.soc_pct : null);
  }
  return [t, kw, wh, soc];
}
