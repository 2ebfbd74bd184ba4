// The dashboard's shell: login, the header every view shares (the connection indicator
// and the emergency stop, which must always be one click away), the live connection to
// the selected station, and the views behind the hash routes:
//   #/                 live station view
//   #/sessions?state=&offset=   history
//   #/sessions/ID      one session: history, result, replayed telemetry, CSV
//   #/params           parameter sets and calibration
import { Api, ApiError, checkKey, storeKey, storedKey } from './api';
import { fill, h } from './dom';
import { LiveClient, liveUrl, type ConnectionState } from './live';
import { LiveModel } from './livemodel';
import type { ChargingMessage, LiveMessage } from './messages';
import { stats } from './stats';
import {
  TERMINAL_STATES,
  type ControllerParams,
  type Session,
  type SessionState,
  type Station,
  type StationStatus,
} from './types';
import { historyView } from './views/history';
import { liveView } from './views/live';
import { paramsView } from './views/params';
import { sessionView } from './views/session';

/** A view: mounted into <main>, torn down when the route changes. */
export interface View {
  unmount(): void;
  /** Called on every animation frame while mounted. */
  frame?(): void;
  /** The live stream or the station status changed. */
  update?(): void;
}

/** What the live view shows of the station's newest session. */
export interface SessionSummary {
  id: string;
  state: SessionState;
  vehicle_id?: string;
  failure?: { reason: string; detail: string } | null;
}

/** How often the station's status is fetched besides the stream's own changes. */
const STATUS_POLL_MS = 2000;

export class App {
  readonly root: HTMLElement;
  api: Api | null = null;
  stations: Station[] = [];
  stationId: string | null = null;
  status: StationStatus | null = null;
  session: SessionSummary | null = null;
  /** The newest EVSE poll of a charging session (the live view shows it for its session). */
  charging: ChargingMessage | null = null;
  /** Counts the polls, so a view redraws the numbers only when a new one came. */
  chargingSeq = 0;
  /** F_ref of the parameters in use (N), for the F_z reference line; null if unknown. */
  fRefN: number | null = null;
  connection: ConnectionState = { kind: 'stopped' };
  readonly model = new LiveModel();
  private live: LiveClient | null = null;
  private view: View | null = null;
  private main: HTMLElement | null = null;
  private connEl: HTMLElement | null = null;
  private estopBtn: HTMLButtonElement | null = null;
  private notice: HTMLElement | null = null;
  private poll: ReturnType<typeof setInterval> | null = null;
  private rateWindowStart: number | null = null;
  private framesAtWindow = 0;
  private redrawsAtWindow = 0;

  constructor(root: HTMLElement) {
    this.root = root;
  }

  start(): void {
    window.addEventListener('hashchange', () => this.route());
    requestAnimationFrame((t) => this.frame(t));
    const key = storedKey();
    if (key) void this.enter(key);
    else this.showLogin();
  }

  // ---- login ---------------------------------------------------------------------

  showLogin(message?: string): void {
    this.leave();
    const error = h('p', { class: 'error', role: 'alert', id: 'login-error' }, message ?? '');
    if (!message) error.hidden = true;
    const input = h('input', {
      id: 'api-key',
      name: 'api_key',
      type: 'password',
      autocomplete: 'off',
      autocapitalize: 'off',
      spellcheck: 'false',
      required: true,
      'aria-describedby': 'login-help login-error',
    });
    const submit = h('button', { type: 'submit', class: 'primary' }, 'Log in');
    const form = h(
      'form',
      { class: 'login card', 'aria-labelledby': 'login-title' },
      h('h1', { id: 'login-title' }, 'TeslaCharge station'),
      h('label', { for: 'api-key' }, 'API key'),
      input,
      h(
        'p',
        { id: 'login-help', class: 'help' },
        'The operator key that teslacharge serve printed (tck_…). It is kept for this browser tab only.',
      ),
      error,
      submit,
    );
    form.addEventListener('submit', (ev) => {
      ev.preventDefault();
      const key = input.value.trim();
      if (!key) return;
      submit.disabled = true;
      void checkKey(key).then((result) => {
        submit.disabled = false;
        if (result === 'ok') {
          storeKey(key);
          void this.enter(key);
        } else {
          error.hidden = false;
          error.textContent =
            result === 'rejected' ? 'That key was not accepted. Check it and try again.' : result;
          input.select();
          input.focus();
        }
      });
    });
    fill(this.root, h('main', { class: 'login-page' }, form));
    input.focus();
  }

  private async enter(key: string): Promise<void> {
    this.api = new Api(key, () => this.logout('Your key is no longer accepted. Log in again.'));
    try {
      this.stations = await this.api.get<Station[]>('/api/v1/stations');
    } catch (e) {
      if (e instanceof ApiError && e.status === 401) return;
      this.showLogin(e instanceof Error ? e.message : String(e));
      return;
    }
    this.buildShell();
    this.selectStation(this.stations[0]?.id ?? null);
    this.poll = setInterval(() => void this.refreshStatus(), STATUS_POLL_MS);
    void this.loadReference();
    this.route();
  }

  logout(message?: string): void {
    storeKey(null);
    this.api = null;
    this.showLogin(message);
  }

  private leave(): void {
    this.view?.unmount();
    this.view = null;
    this.live?.stop();
    this.live = null;
    if (this.poll !== null) clearInterval(this.poll);
    this.poll = null;
    this.main = null;
    this.connEl = null;
    this.estopBtn = null;
  }

  // ---- shell ---------------------------------------------------------------------

  private buildShell(): void {
    const select = h('select', { id: 'station-select', 'aria-label': 'Station' });
    for (const s of this.stations) select.append(h('option', { value: s.id }, s.id));
    select.addEventListener('change', () => this.selectStation(select.value));
    this.connEl = h('span', { id: 'connection', class: 'conn', role: 'status', 'aria-live': 'polite' });
    this.estopBtn = h(
      'button',
      { id: 'estop', class: 'estop', type: 'button', title: 'Stops the arm where it is and aborts the session' },
      'EMERGENCY STOP',
    );
    this.estopBtn.addEventListener('click', () => void this.estop());
    this.notice = h('div', { id: 'notice', class: 'notice', role: 'alert', hidden: true });
    const nav = h(
      'nav',
      { 'aria-label': 'Views' },
      h('a', { href: '#/' }, 'Live'),
      h('a', { href: '#/sessions' }, 'History'),
      h('a', { href: '#/params' }, 'Parameters'),
    );
    const logout = h('button', { type: 'button', class: 'quiet' }, 'Log out');
    logout.addEventListener('click', () => this.logout());
    this.main = h('main', { id: 'main', tabindex: '-1' });
    fill(
      this.root,
      h(
        'header',
        { class: 'top' },
        h('span', { class: 'brand' }, 'TeslaCharge'),
        nav,
        h('label', { class: 'station-pick' }, 'Station ', select),
        this.connEl,
        logout,
        this.estopBtn,
      ),
      this.notice,
      this.main,
    );
    this.renderConnection();
  }

  /** A message under the header (errors of actions taken from any view). */
  say(text: string, kind: 'error' | 'info' = 'info'): void {
    if (!this.notice) return;
    this.notice.hidden = false;
    this.notice.className = `notice ${kind}`;
    this.notice.textContent = text;
  }

  private route(): void {
    if (!this.api || !this.main) return;
    this.view?.unmount();
    this.view = null;
    stats.replayPoints = 0;
    stats.chargingPoints = 0;
    const hash = location.hash.replace(/^#/, '') || '/';
    const [path = '/', query = ''] = hash.split('?');
    const params = new URLSearchParams(query);
    const main = this.main;
    main.replaceChildren();
    const sessionMatch = /^\/sessions\/([0-9a-f]{32})$/.exec(path);
    if (sessionMatch?.[1]) this.view = sessionView(this, main, sessionMatch[1]);
    else if (path === '/sessions') this.view = historyView(this, main, params);
    else if (path === '/params') this.view = paramsView(this, main);
    else this.view = liveView(this, main);
    for (const a of this.root.querySelectorAll('nav a')) {
      const href = a.getAttribute('href') ?? '';
      const current = href === '#/' ? path === '/' : path.startsWith(href.slice(1));
      if (current) a.setAttribute('aria-current', 'page');
      else a.removeAttribute('aria-current');
    }
  }

  // ---- the station and its stream ------------------------------------------------

  get station(): Station | undefined {
    return this.stations.find((s) => s.id === this.stationId);
  }

  private selectStation(id: string | null): void {
    this.live?.stop();
    this.live = null;
    this.stationId = id;
    this.status = this.station?.status ?? null;
    this.session = null;
    this.charging = null;
    this.chargingSeq++;
    this.model.reset(null);
    if (this.estopBtn) {
      this.estopBtn.disabled = id === null;
      this.estopBtn.setAttribute('aria-label', `Emergency stop station ${id ?? ''}`);
    }
    if (id === null) return;
    if (!this.api) return;
    this.live = new LiveClient({
      url: liveUrl(location, id),
      key: this.api.key,
      onMessage: (m) => this.onLive(m),
      onState: (s) => {
        this.connection = s;
        stats.connection = s.kind;
        if (this.live) stats.connections = this.live.opened;
        this.renderConnection();
      },
      onBadFrame: (e) => {
        stats.badFrames++;
        console.warn('live: a frame that does not parse:', e);
      },
    });
    this.live.start();
    this.view?.update?.();
  }

  private onLive(m: LiveMessage): void {
    switch (m.type) {
      case 'sample':
        this.model.add(m);
        stats.samples = this.model.received;
        return;
      case 'charging': {
        // Ten a second: the view updates its numbers on the next frame, and is told
        // (to show the charging panel) only at a session's first poll.
        const first = this.charging?.session_id !== m.session_id;
        this.charging = m;
        this.chargingSeq++;
        stats.chargingPolls++;
        if (!first) return;
        break;
      }
      case 'snapshot':
        this.status = m.station;
        if (m.session) this.setSession(m.session);
        break;
      case 'state':
        this.session = {
          ...(this.session?.id === m.session_id ? this.session : {}),
          id: m.session_id,
          state: m.to,
        };
        if (m.to === 'queued' || m.to === 'preparing') this.model.reset(m.session_id);
        if (TERMINAL_STATES.has(m.to)) void this.refreshSession(m.session_id);
        // A state change moves the status too (current, queue, lock): do not wait for
        // the next poll.
        void this.refreshStatus();
        break;
      case 'station':
        this.status = m.status;
        break;
      case 'lagged':
        stats.lagged += m.missed;
        break;
    }
    this.view?.update?.();
  }

  setSession(s: Session): void {
    this.session = { id: s.id, state: s.state, vehicle_id: s.vehicle_id, failure: s.failure };
  }

  private async refreshSession(id: string): Promise<void> {
    if (!this.api) return;
    try {
      const s = await this.api.get<Session>(`/api/v1/sessions/${id}`);
      if (this.session?.id === id) {
        this.setSession(s);
        this.view?.update?.();
      }
    } catch {
      // The stream already said where it ended; the detail can wait for the next look.
    }
  }

  async refreshStatus(): Promise<void> {
    if (!this.api || !this.stationId) return;
    const id = this.stationId;
    try {
      const st = await this.api.get<Station>(`/api/v1/stations/${encodeURIComponent(id)}`);
      if (this.stationId !== id) return;
      this.stations = this.stations.map((s) => (s.id === id ? st : s));
      this.status = st.status;
      this.view?.update?.();
    } catch {
      // The connection indicator and the next poll tell the story.
    }
  }

  /** F_ref of the active parameter set (operators may read the parameters). */
  async loadReference(): Promise<void> {
    if (!this.api) return;
    try {
      const p = await this.api.get<ControllerParams>('/api/v1/controller/params');
      const active = p.sets.find((s) => s.id === p.active_id);
      const f = active?.config.params?.f_ref_n ?? p.paper_default.params.f_ref_n;
      this.fRefN = typeof f === 'number' ? f : null;
    } catch {
      this.fRefN = null;
    }
  }

  private renderConnection(): void {
    const el = this.connEl;
    if (!el) return;
    const c = this.connection;
    let text: string;
    switch (c.kind) {
      case 'open':
        text = 'Live: connected';
        break;
      case 'connecting':
        text = c.attempt > 1 ? `Live: reconnecting (attempt ${c.attempt})…` : 'Live: connecting…';
        break;
      case 'waiting':
        text = `Live: disconnected — retrying in ${(Math.max(0, c.retryAt - Date.now()) / 1000).toFixed(0)} s`;
        break;
      case 'stopped':
        text = 'Live: off';
        break;
    }
    el.textContent = text;
    el.dataset.state = c.kind;
  }

  async estop(): Promise<void> {
    const id = this.stationId;
    if (!this.api || !id) return;
    try {
      const r = await this.api.post<{
        aborted_session: string | null;
        robot_stop_confirmed: boolean;
        charging_off_confirmed: boolean;
      }>(
        `/api/v1/stations/${encodeURIComponent(id)}/estop`,
      );
      this.say(
        `Emergency stop sent to ${id}: ${
          r.aborted_session ? `session ${r.aborted_session.slice(0, 8)} aborted` : 'no session was running'
        }; robot stop ${r.robot_stop_confirmed ? 'confirmed' : 'NOT confirmed — check the robot'}; charging ${
          r.charging_off_confirmed ? 'off' : 'NOT confirmed off — check the EVSE'
        }.`,
        r.robot_stop_confirmed && r.charging_off_confirmed ? 'info' : 'error',
      );
    } catch (e) {
      this.say(`Emergency stop FAILED: ${e instanceof Error ? e.message : String(e)}`, 'error');
    }
    void this.refreshStatus();
  }

  // ---- animation -----------------------------------------------------------------

  private frame(now: number): void {
    stats.frames++;
    // Rates over windows of a second, counted from the first frame.
    if (this.rateWindowStart === null) {
      this.rateWindowStart = now;
      this.framesAtWindow = stats.frames;
      this.redrawsAtWindow = stats.redraws;
    } else if (now - this.rateWindowStart >= 1000) {
      const dt = (now - this.rateWindowStart) / 1000;
      stats.fps = Math.round((stats.frames - this.framesAtWindow) / dt);
      stats.redrawsPerS = Math.round((stats.redraws - this.redrawsAtWindow) / dt);
      this.rateWindowStart = now;
      this.framesAtWindow = stats.frames;
      this.redrawsAtWindow = stats.redraws;
      if (this.connection.kind === 'waiting') this.renderConnection();
    }
    try {
      this.view?.frame?.();
    } catch (e) {
      console.error('frame:', e);
    }
    requestAnimationFrame((t) => this.frame(t));
  }
}
