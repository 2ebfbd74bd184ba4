// One session: its state history, its result or failure, its charge (what the EVSE
// delivered, and over time), the stored telemetry in the live view's plots (all at once,
// or replayed at speed), and the CSV download.
import type { App, View } from '../app';
import { carText, chargingColumns, cpText, ENDED_TEXT, pctText, targetText, whText } from '../charging';
import { facts, fill, h, stateBadge } from '../dom';
import { COL, type PhaseMarker } from '../columns';
import { telemetryColumns, type Col } from '../telemetry';
import { ChargingPlot, PlotSet } from '../plots';
import { stats } from '../stats';
import { TERMINAL_STATES, type ChargingDoc, type ChargingResult, type Session, type TelemetryDoc } from '../types';
import { deg, fmt, mm } from '../units';
import { LIVE_WINDOW_S } from '../livemodel';

/** A result's value for people: radians as degrees and metres as millimetres. */
function resultRows(result: Record<string, unknown>, prefix = ''): [string, string][] {
  const rows: [string, string][] = [];
  for (const [k, v] of Object.entries(result)) {
    const name = prefix + k;
    if (typeof v === 'number') {
      if (name.endsWith('_rad')) rows.push([`${name.slice(0, -4)} (deg)`, fmt(deg(v), 2)]);
      else if (name.endsWith('_m')) rows.push([`${name.slice(0, -2)} (mm)`, fmt(mm(v), 2)]);
      else rows.push([name, Number.isInteger(v) ? String(v) : fmt(v, 3)]);
    } else if (v !== null && typeof v === 'object' && !Array.isArray(v)) {
      rows.push(...resultRows(v as Record<string, unknown>, `${name}.`));
    } else if (v !== null) {
      rows.push([name, typeof v === 'string' ? v : JSON.stringify(v)]);
    }
  }
  return rows;
}

/** The result's `charging`: what the EVSE delivered and how the charge ended. */
function chargingResult(s: Session): HTMLElement {
  const c: ChargingResult | null | undefined = s.result?.charging;
  const section = h('section', { id: 'charging-result', 'aria-labelledby': 'charging-result-title' }, h('h2', { id: 'charging-result-title' }, 'Charge'));
  if (!c) {
    section.append(
      h(
        'p',
        { class: 'help' },
        !TERMINAL_STATES.has(s.state)
          ? 'The session has not ended yet.'
          : s.result && s.result.charging === null
            ? 'No charge: the session ended before charging began.'
            : 'No charge was recorded for this session.',
      ),
    );
    return section;
  }
  const soc =
    c.soc_start_pct === null && c.soc_end_pct === null
      ? 'not known (the car does not tell the station)'
      : `${pctText(c.soc_start_pct)} → ${pctText(c.soc_end_pct)}`;
  const rows: [string, Node | string][] = [
    ['How it ended', h('span', {}, h('code', { id: 'charging-ended' }, c.ended), ENDED_TEXT[c.ended] ? ` (${ENDED_TEXT[c.ended]})` : '')],
    ['Energy delivered', h('span', { id: 'charging-result-energy' }, whText(c.energy_wh))],
    ['Duration', `${fmt(c.duration_s, 1)} s`],
    ['State of charge', h('span', { id: 'charging-result-soc' }, soc)],
    ['Target', targetText(c.target)],
  ];
  if (c.fault) {
    rows.push(['Fault', h('span', { class: 'bad', id: 'charging-fault' }, `${c.fault.reason}: ${c.fault.detail}`)]);
  }
  section.append(facts(rows));
  return section;
}

export function sessionView(app: App, main: HTMLElement, id: string): View {
  const head = h('section', { class: 'card wide', 'aria-labelledby': 'session-page-title' }, h('p', {}, 'Loading…'));
  const plotsEl = h('div', { class: 'plots', id: 'replay-plots' });
  const replayBtn = h('button', { type: 'button', id: 'replay', disabled: true }, 'Replay at 2×');
  const csvBtn = h('button', { type: 'button', id: 'download-csv', class: 'primary' }, 'Download CSV');
  const plotNote = h('p', { class: 'help', id: 'replay-note' }, 'Loading the telemetry…');
  const chargingPlotEl = h('div', { class: 'plots', id: 'charging-plot' });
  const chargingNote = h('p', { class: 'help', id: 'charging-note' }, 'Loading the charge…');
  let chargingPlot: ChargingPlot | null = null;
  main.append(
    head,
    h(
      'section',
      { class: 'card wide', 'aria-labelledby': 'charging-plot-title' },
      h('h2', { id: 'charging-plot-title' }, 'Charging over time'),
      chargingNote,
      chargingPlotEl,
    ),
    h(
      'section',
      { class: 'card wide', 'aria-labelledby': 'telemetry-title' },
      h('h2', { id: 'telemetry-title' }, 'Telemetry'),
      h('div', { class: 'toolbar' }, csvBtn, replayBtn),
      plotNote,
      plotsEl,
    ),
  );
  const plots = new PlotSet(plotsEl, null);
  let alive = true;
  let data: { cols: Col[]; markers: PhaseMarker[] } | null = null;
  let replay: { start: number; speed: number } | null = null;

  csvBtn.addEventListener('click', () => {
    csvBtn.disabled = true;
    void app
      .api!.blob(`/api/v1/sessions/${id}/telemetry?format=csv`)
      .then((blob) => {
        // The API needs the Bearer header, so a plain link cannot fetch it: download the
        // blob through an object URL instead.
        const url = URL.createObjectURL(blob);
        const a = h('a', { href: url, download: `session-${id}.csv` });
        document.body.append(a);
        a.click();
        a.remove();
        setTimeout(() => URL.revokeObjectURL(url), 10_000);
      })
      .catch((e: unknown) => app.say(e instanceof Error ? e.message : String(e), 'error'))
      .finally(() => {
        csvBtn.disabled = false;
      });
  });

  replayBtn.addEventListener('click', () => {
    if (!data || data.cols[COL.t]?.length === 0) return;
    replay = { start: performance.now(), speed: 2 };
    plots.windowS = LIVE_WINDOW_S;
  });

  app
    .api!.get<Session>(`/api/v1/sessions/${id}`)
    .then((s) => {
      if (!alive) return;
      const rows: [string, Node | string][] = [
        ['State', stateBadge(s.state, 'page-session-state')],
        ['Station', s.station_id],
        ['Vehicle', s.vehicle_id],
        ['Created', new Date(s.created_at_ms).toLocaleString()],
      ];
      if (s.scenario) {
        const sc = s.scenario;
        rows.push([
          'Scenario',
          `θx ${String(sc.angle_x_deg)}°, θy ${String(sc.angle_y_deg)}°, yaw ${String(sc.yaw_deg)}°, offset ${JSON.stringify(sc.offset_mm)} mm, seed ${String(sc.seed)}`,
        ]);
        if (sc.car) rows.push(['Car', h('span', { id: 'session-car' }, carText(sc.car))]);
      }
      rows.push(['Charge target', h('span', { id: 'session-target' }, targetText(s.target))]);
      // The charge has its own section; the rest of the result is listed as it comes.
      const { charging: _charging, ...otherResult } = s.result ?? {};
      fill(
        head,
        h('h1', { id: 'session-page-title' }, `Session ${s.id}`),
        facts(rows),
        s.failure
          ? h('div', { class: 'failure', id: 'failure' }, h('h2', {}, 'Why it ended'), h('p', {}, h('strong', {}, s.failure.reason), ': ', s.failure.detail))
          : null,
        chargingResult(s),
        s.result && Object.keys(otherResult).length ? [h('h2', {}, 'Result'), facts(resultRows(otherResult))] : null,
        h('h2', {}, 'State history'),
        h(
          'table',
          { class: 'list', id: 'state-history' },
          h('thead', {}, h('tr', {}, ['When', 'From', 'To', 'Control pilot', 'Detail'].map((c) => h('th', { scope: 'col' }, c)))),
          h(
            'tbody',
            {},
            (s.history ?? []).map((e) =>
              h(
                'tr',
                // A control-pilot change while charging (from and to both `charging`).
                e.cp_state ? { class: 'cp-event', 'data-cp': e.cp_state } : {},
                h('td', {}, new Date(e.at_ms).toLocaleTimeString(undefined, { hour12: false }) + `.${String(e.at_ms % 1000).padStart(3, '0')}`),
                h('td', {}, e.from ?? '–'),
                h('td', {}, stateBadge(e.to)),
                h('td', {}, e.cp_state ? cpText(e.cp_state) : ''),
                h('td', {}, e.detail ?? ''),
              ),
            ),
          ),
        ),
      );
      return app.api!.get<ChargingDoc>(s.links?.charging ?? `/api/v1/sessions/${id}/charging`).then(
        (doc) => {
          if (!alive) return;
          const [t, kw, wh] = chargingColumns(doc);
          if (t.length === 0) {
            chargingNote.textContent = TERMINAL_STATES.has(s.state)
              ? 'No EVSE polls were stored for this session (it did not charge).'
              : 'No EVSE polls yet: the session has not charged (reload the page once it has).';
            return;
          }
          const last = doc.samples.at(-1);
          chargingNote.textContent = `${t.length} EVSE polls over ${fmt(t.at(-1), 1)} s (about ten a second); the last: ${cpText(last?.cp_state)}, ${whText(last?.energy_wh)} delivered.`;
          chargingPlot = new ChargingPlot(chargingPlotEl);
          chargingPlot.setData(t, kw, wh);
          stats.chargingPoints = chargingPlot.length;
        },
        (e: unknown) => {
          if (alive) chargingNote.textContent = e instanceof Error ? e.message : String(e);
        },
      );
    })
    .catch((e: unknown) => {
      if (!alive) return;
      fill(head, h('p', { class: 'error', role: 'alert' }, e instanceof Error ? e.message : String(e)));
      if (chargingPlot === null) chargingNote.textContent = 'The session could not be loaded.';
    });

  app
    .api!.get<TelemetryDoc>(`/api/v1/sessions/${id}/telemetry?format=json`)
    .then((doc) => {
      if (!alive) return;
      data = telemetryColumns(doc);
      const n = doc.samples.length;
      plotNote.textContent = n
        ? `${n} stored samples (plug-in and plug-out; controller time on the x axis).`
        : 'No telemetry was stored for this session (it ended before the arm moved under force control).';
      replayBtn.disabled = n === 0;
      plots.setData(data.cols, data.markers, app.fRefN);
      stats.replayPoints = plots.length;
    })
    .catch((e: unknown) => {
      if (alive) plotNote.textContent = e instanceof Error ? e.message : String(e);
    });

  return {
    frame() {
      if (!replay || !data) return;
      const t = data.cols[COL.t] as (number | null)[];
      const t0 = t[0] ?? 0;
      const until = t0 + ((performance.now() - replay.start) / 1000) * replay.speed;
      let n = 0;
      while (n < t.length && (t[n] ?? 0) <= until) n++;
      if (n >= t.length) {
        replay = null;
        plots.windowS = null;
        plots.setData(data.cols, data.markers, app.fRefN);
        return;
      }
      plots.setData(
        data.cols.map((c) => c.slice(0, n)),
        data.markers.filter((m) => m.t <= until),
        app.fRefN,
      );
    },
    unmount() {
      alive = false;
      plots.destroy();
      chargingPlot?.destroy();
    },
  };
}
