// The station view: health, the session in progress, the controls, and the live plots.
import type { App, View } from '../app';
import { ApiError } from '../api';
import { cpText, evseText, kwText, pctText, whText } from '../charging';
import { facts, fill, h, stateBadge } from '../dom';
import { LIVE_WINDOW_S } from '../livemodel';
import { PlotSet } from '../plots';
import { CAR_PROFILES, formValues, sessionBody } from '../startform';
import { stats } from '../stats';
import { TERMINAL_STATES, type Session } from '../types';
import { fmt } from '../units';

function yesNo(v: boolean | undefined): string {
  return v === undefined ? '–' : v ? 'yes' : 'no';
}

function numberInput(name: string, label: string, value: string, attrs: Record<string, string | boolean> = {}) {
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

  // The charge of the session on the card, from the EVSE's polls (about ten a second):
  // built once, its numbers rewritten in place on the next frame after a poll.
  const cpEl = h('span', { id: 'charging-cp' }, '–');
  const powerEl = h('span', { id: 'charging-power' }, '–');
  const energyEl = h('span', { id: 'charging-energy' }, '–');
  const socEl = h('span', { id: 'charging-soc' }, '–');
  const chargingEl = h(
    'div',
    { class: 'charging', id: 'charging' },
    h('h3', {}, 'Charging'),
    facts([
      ['Control pilot', cpEl],
      ['Power', powerEl],
      ['Energy delivered', energyEl],
      ['State of charge', socEl],
    ]),
  );
  let chargingShown = -1;
  function renderCharging(): void {
    if (chargingShown === app.chargingSeq) return;
    chargingShown = app.chargingSeq;
    const c = app.charging !== null && app.charging.session_id === app.session?.id ? app.charging : null;
    const show = (el: HTMLElement, text: string, value: string | number | null | undefined) => {
      el.textContent = text;
      // The raw value too, for a test to read without parsing the text.
      el.dataset.value = value === null || value === undefined ? '' : String(value);
    };
    show(cpEl, cpText(c?.cp_state), c?.cp_state);
    show(powerEl, kwText(c?.power_w), c?.power_w);
    show(energyEl, whText(c?.energy_wh), c?.energy_wh);
    show(socEl, pctText(c?.soc_pct), c?.soc_pct);
  }

  function renderHealth(): void {
    const st = app.status;
    const station = app.station;
    const rows: [string, Node | string][] = [
      ['Healthy', h('span', { class: st?.healthy ? 'ok' : 'bad', id: 'healthy' }, st ? (st.healthy ? 'yes' : `no — ${st.problem ?? ''}`) : '–')],
      ['Robot mode', st?.robot?.robot_mode ?? 'not connected'],
      ['Safety mode', st?.robot?.safety_mode ?? '–'],
      ['Control script running', yesNo(st?.robot?.program_running)],
      ['FT-150 stream', st?.ft ? `${fmt(st.ft.rate_hz, 0)} Hz, newest ${fmt(st.ft.age_ms, 0)} ms old${st.ft.streaming ? '' : ' (stale)'}` : 'not connected'],
      ['EVSE', h('span', { id: 'evse', class: st?.evse && !st.evse.connected ? 'bad' : null }, evseText(st?.evse))],
      ['Controller', station ? `${station.controller}, ${fmt(station.control_rate_hz, 0)} Hz` : '–'],
      ['Parameters in use', st?.parameter_set ? `${st.parameter_set.name} (#${st.parameter_set.id})` : 'the paper’s (Tables II and III)'],
      ['Queue', station ? `${st?.queued ?? 0} of ${station.queue_capacity}` : '–'],
      ['In service', h('span', { id: 'in-service', class: st?.in_service === false ? 'bad' : null }, st?.in_service === false ? 'no — its charging network made it inoperative' : st ? 'yes' : '–')],
    ];
    const locked = st ? (st.locked ?? st.locked_by !== null) : false;
    const by = st?.locked_by ? ` by session ${st.locked_by.slice(0, 8)}` : '';
    const lock = locked
      ? h(
          'div',
          { class: 'locked', id: 'lock' },
          h('p', {}, h('strong', {}, 'Station locked'), `${by}: a session ended while the plug may be in the car. Check the car, then acknowledge.`),
          ackBtn,
        )
      : null;
    fill(health, h('h2', { id: 'health-title' }, `Station ${app.stationId ?? ''}`), facts(rows), lock);
  }

  function renderSession(): void {
    const s = app.session;
    const active = s !== null && !TERMINAL_STATES.has(s.state);
    stopBtn.disabled = !active;
    // Shown from the charging state on, and after it with the last poll's numbers.
    const charging = s !== null && (s.state === 'charging' || app.charging?.session_id === s.id);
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
            charging ? chargingEl : null,
            active ? stopBtn : null,
          ]
        : h('p', {}, 'No session since this page opened.'),
    );
  }

  function update(): void {
    renderHealth();
    renderSession();
    chargingShown = -1;
    renderCharging();
  }
  update();

  return {
    update,
    frame() {
      renderCharging();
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
    ),
    h(
      'p',
      { class: 'help' },
      `The car behind the socket, and where its charge ends: without a target it charges until it is full, or for at most ${fmt(station.limits.max_charge_s, 0)} s.`,
    ),
    h(
      'div',
      { class: 'fields' },
      h(
        'div',
        { class: 'field' },
        h('label', { for: 'start-car' }, 'Car'),
        h(
          'select',
          { id: 'start-car', name: 'car' },
          CAR_PROFILES.map((p) => h('option', { value: p.name, selected: p.name === 'demo' }, p.label)),
        ),
      ),
      numberInput('soc_pct', 'State of charge on arrival (%)', '50', { min: '0', max: '100' }),
      numberInput('target_energy_wh', 'Energy target (Wh, empty: until full)', '', { min: '0', max: '200000', required: false }),
    ),
    error,
    submit,
  );
  form.addEventListener('submit', (ev) => {
    ev.preventDefault();
    let body;
    try {
      body = sessionBody(station.id, bay.socket_pose, formValues(new FormData(form)));
    } catch (e) {
      error.hidden = false;
      error.textContent = e instanceof Error ? e.message : String(e);
      return;
    }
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
