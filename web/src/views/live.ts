// The station view: health, the session in progress, the controls, and the live plots.
import type { App, View } from '../app';
import { ApiError } from '../api';
import { facts, fill, h, stateBadge } from '../dom';
import { LIVE_WINDOW_S } from '../livemodel';
import { PlotSet } from '../plots';
import { stats } from '../stats';
import { TERMINAL_STATES, type Session } from '../types';
import { fmt } from '../units';

function yesNo(v: boolean | undefined): string {
  return v === undefined ? '–' : v ? 'yes' : 'no';
}

function numberInput(name: string, label: string, value: string, attrs: Record<string, string> = {}) {
  const id = `start-${name}`;
  return h(
    'div',
    { class: 'field' },
    h('label', { for: id }, label),
    h('input', { id, name, type: 'number', inputmode: 'decimal', step: 'any', value, required: true, ...attrs }),
  );
}

export function liveView(app: App, main: HTMLElement): View {
  const health = h('section', { class: 'card', 'aria-labelledby': 'health-title' });
  const sessionCard = h('section', { class: 'card', 'aria-labelledby': 'session-title' });
  const control = h('section', { class: 'card', 'aria-labelledby': 'start-title' });
  const plotsEl = h('div', { class: 'plots', id: 'live-plots' });
  const sampleCount = h('span', { id: 'sample-count' }, '0');
  main.append(
    h('h1', { class: 'visually-hidden' }, 'Live station view'),
    h('div', { class: 'grid' }, health, sessionCard, control),
    h(
      'section',
      { class: 'card wide', 'aria-labelledby': 'plots-title' },
      h('h2', { id: 'plots-title' }, `Live plots (last ${LIVE_WINDOW_S} s)`),
      h('p', { class: 'help' }, 'Samples received: ', sampleCount, '. Samples flow while the arm plugs in and out; dotted lines mark phases, grey bands the charging in between.'),
      plotsEl,
    ),
  );
  const plots = new PlotSet(plotsEl, LIVE_WINDOW_S);
  buildStartForm(app, control);

  const stopBtn = h('button', { type: 'button', id: 'stop-session' }, 'Stop session');
  stopBtn.addEventListener('click', () => void stopSession(app, stopBtn));
  const ackBtn = h('button', { type: 'button', id: 'ack', class: 'primary' }, 'Acknowledge: the plug is out, unlock the station');
  ackBtn.addEventListener('click', () => void acknowledge(app, ackBtn));

  function renderHealth(): void {
    const st = app.status;
    const station = app.station;
    const rows: [string, Node | string][] = [
      ['Healthy', h('span', { class: st?.healthy ? 'ok' : 'bad', id: 'healthy' }, st ? (st.healthy ? 'yes' : `no — ${st.problem ?? ''}`) : '–')],
      ['Robot mode', st?.robot?.robot_mode ?? 'not connected'],
      ['Safety mode', st?.robot?.safety_mode ?? '–'],
      ['Control script running', yesNo(st?.robot?.program_running)],
      ['FT-150 stream', st?.ft ? `${fmt(st.ft.rate_hz, 0)} Hz, newest ${fmt(st.ft.age_ms, 0)} ms old${st.ft.streaming ? '' : ' (stale)'}` : 'not connected'],
      ['Controller', station ? `${station.controller}, ${fmt(station.control_rate_hz, 0)} Hz` : '–'],
      ['Parameters in use', st?.parameter_set ? `${st.parameter_set.name} (#${st.parameter_set.id})` : 'the paper’s (Tables II and III)'],
      ['Queue', station ? `${st?.queued ?? 0} of ${station.queue_capacity}` : '–'],
    ];
    const lock = st?.locked_by
      ? h(
          'div',
          { class: 'locked', id: 'lock' },
          h('p', {}, h('strong', {}, 'Station locked'), ` by session ${st.locked_by.slice(0, 8)}: it ended while the plug may be in the car. Check the car, then acknowledge.`),
          ackBtn,
        )
      : null;
    fill(health, h('h2', { id: 'health-title' }, `Station ${app.stationId ?? ''}`), facts(rows), lock);
  }

  function renderSession(): void {
    const s = app.session;
    const active = s !== null && !TERMINAL_STATES.has(s.state);
    stopBtn.disabled = !active;
    fill(
      sessionCard,
      h('h2', { id: 'session-title' }, active ? 'Session in progress' : 'Last session'),
      s
        ? [
            facts([
              ['Session', h('a', { href: `#/sessions/${s.id}`, id: 'session-link' }, s.id.slice(0, 8))],
              ['State', stateBadge(s.state, 'session-state')],
              ['Vehicle', s.vehicle_id ?? '–'],
              ...(s.failure
                ? ([['Why', h('span', { id: 'session-card-why' }, `${s.failure.reason}: ${s.failure.detail}`)]] as [string, Node][])
                : []),
            ]),
            active ? stopBtn : null,
          ]
        : h('p', {}, 'No session since this page opened.'),
    );
  }

  function update(): void {
    renderHealth();
    renderSession();
  }
  update();

  return {
    update,
    frame() {
      const m = app.model;
      if (!m.dirty) return;
      m.dirty = false;
      plots.setData(m.ring.columnsView(), m.markers, app.fRefN);
      stats.redraws++;
      stats.livePoints = plots.length;
      sampleCount.textContent = String(m.received);
    },
    unmount() {
      plots.destroy();
      // The next live view draws what the model holds.
      app.model.dirty = true;
    },
  };
}

function buildStartForm(app: App, el: HTMLElement): void {
  const station = app.station;
  if (!station?.simulated || !station.bay) {
    fill(
      el,
      h('h2', { id: 'start-title' }, 'Start a session'),
      h('p', {}, 'Sessions for a real station come from the parking app, with the camera’s socket pose (POST /api/v1/sessions).'),
    );
    return;
  }
  const bay = station.bay;
  const error = h('p', { class: 'error', role: 'alert', id: 'start-error', hidden: true });
  const submit = h('button', { type: 'submit', class: 'primary', id: 'start-session' }, 'Start session');
  const form = h(
    'form',
    { id: 'start-form' },
    h('p', { class: 'help' }, 'A simulated car: the camera’s estimate is off by these errors, which the controller must correct by feel.'),
    h(
      'div',
      { class: 'field' },
      h('label', { for: 'start-vehicle' }, 'Vehicle'),
      h('input', { id: 'start-vehicle', name: 'vehicle_id', value: 'sim-car', required: true, maxlength: '100' }),
    ),
    h(
      'div',
      { class: 'fields' },
      numberInput('angle_x_deg', 'θx error (deg)', '4', { min: '-15', max: '15' }),
      numberInput('angle_y_deg', 'θy error (deg)', '4', { min: '-15', max: '15' }),
      numberInput('yaw_deg', 'Yaw error (deg)', '0', { min: '-15', max: '15' }),
      numberInput('offset_x_mm', 'Offset x (mm)', '0', { min: '-10', max: '10' }),
      numberInput('offset_y_mm', 'Offset y (mm)', '0', { min: '-10', max: '10' }),
      numberInput('seed', 'Noise seed', '1', { min: '0', step: '1' }),
      numberInput('charge_s', 'Charging time (s)', '2', { min: '0', max: String(station.limits.max_charge_s) }),
    ),
    error,
    submit,
  );
  form.addEventListener('submit', (ev) => {
    ev.preventDefault();
    const f = new FormData(form);
    const num = (k: string) => Number(f.get(k));
    const body = {
      station_id: station.id,
      vehicle_id: String(f.get('vehicle_id') ?? ''),
      socket_pose: bay.socket_pose,
      scenario: {
        angle_x_deg: num('angle_x_deg'),
        angle_y_deg: num('angle_y_deg'),
        yaw_deg: num('yaw_deg'),
        offset_mm: [num('offset_x_mm'), num('offset_y_mm')],
        seed: Math.trunc(num('seed')),
        charge_s: num('charge_s'),
      },
    };
    submit.disabled = true;
    error.hidden = true;
    void app
      .api!.post<Session>('/api/v1/sessions', body)
      .then((s) => {
        app.setSession(s);
        app.model.reset(s.id);
        void app.refreshStatus();
      })
      .catch((e: unknown) => {
        error.hidden = false;
        error.textContent = e instanceof Error ? e.message : String(e);
      })
      .finally(() => {
        submit.disabled = false;
      });
  });
  fill(el, h('h2', { id: 'start-title' }, 'Start a simulated session'), form);
}

async function stopSession(app: App, btn: HTMLButtonElement): Promise<void> {
  const s = app.session;
  if (!app.api || !s) return;
  btn.disabled = true;
  try {
    await app.api.post(`/api/v1/sessions/${s.id}/stop`);
    app.say(`Stopping session ${s.id.slice(0, 8)}: charging ends and the plug comes out.`);
  } catch (e) {
    app.say(e instanceof Error ? e.message : String(e), 'error');
    btn.disabled = false;
  }
}

async function acknowledge(app: App, btn: HTMLButtonElement): Promise<void> {
  const id = app.stationId;
  if (!app.api || !id) return;
  btn.disabled = true;
  try {
    const r = await app.api.post<{ unlocked_session: string | null }>(`/api/v1/stations/${encodeURIComponent(id)}/ack`);
    app.say(r.unlocked_session ? `Station ${id} unlocked (session ${r.unlocked_session.slice(0, 8)}).` : `Station ${id} was not locked.`);
  } catch (e) {
    app.say(
      e instanceof ApiError && e.status === 403 ? 'Only an operator key may acknowledge.' : e instanceof Error ? e.message : String(e),
      'error',
    );
  } finally {
    btn.disabled = false;
  }
  await app.refreshStatus();
}
