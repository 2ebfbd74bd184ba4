// One session: its state history, its result or failure, the stored telemetry in the
// live view's plots (all at once, or replayed at speed), and the CSV download.
import type { App, View } from '../app';
import { facts, fill, h, stateBadge } from '../dom';
import { COL, type PhaseMarker } from '../columns';
import { telemetryColumns, type Col } from '../telemetry';
import { PlotSet } from '../plots';
import { stats } from '../stats';
import type { Session, TelemetryDoc } from '../types';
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

export function sessionView(app: App, main: HTMLElement, id: string): View {
  const head = h('section', { class: 'card wide', 'aria-labelledby': 'session-page-title' }, h('p', {}, 'Loading…'));
  const plotsEl = h('div', { class: 'plots', id: 'replay-plots' });
  const replayBtn = h('button', { type: 'button', id: 'replay', disabled: true }, 'Replay at 2×');
  const csvBtn = h('button', { type: 'button', id: 'download-csv', class: 'primary' }, 'Download CSV');
  const plotNote = h('p', { class: 'help', id: 'replay-note' }, 'Loading the telemetry…');
  main.append(
    head,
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
          `θx ${String(sc.angle_x_deg)}°, θy ${String(sc.angle_y_deg)}°, yaw ${String(sc.yaw_deg)}°, offset ${JSON.stringify(sc.offset_mm)} mm, seed ${String(sc.seed)}, charge ${String(sc.charge_s)} s`,
        ]);
      }
      fill(
        head,
        h('h1', { id: 'session-page-title' }, `Session ${s.id}`),
        facts(rows),
        s.failure
          ? h('div', { class: 'failure', id: 'failure' }, h('h2', {}, 'Why it ended'), h('p', {}, h('strong', {}, s.failure.reason), ': ', s.failure.detail))
          : null,
        s.result ? [h('h2', {}, 'Result'), facts(resultRows(s.result))] : null,
        h('h2', {}, 'State history'),
        h(
          'table',
          { class: 'list', id: 'state-history' },
          h('thead', {}, h('tr', {}, ['When', 'From', 'To', 'Detail'].map((c) => h('th', { scope: 'col' }, c)))),
          h(
            'tbody',
            {},
            (s.history ?? []).map((e) =>
              h(
                'tr',
                {},
                h('td', {}, new Date(e.at_ms).toLocaleTimeString(undefined, { hour12: false }) + `.${String(e.at_ms % 1000).padStart(3, '0')}`),
                h('td', {}, e.from ?? '–'),
                h('td', {}, stateBadge(e.to)),
                h('td', {}, e.detail ?? ''),
              ),
            ),
          ),
        ),
      );
    })
    .catch((e: unknown) => {
      if (alive) fill(head, h('p', { class: 'error', role: 'alert' }, e instanceof Error ? e.message : String(e)));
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
    },
  };
}
