// The station's live stream, kept open: reconnects with backoff when the socket drops
// (a restarted service, a tablet leaving Wi-Fi), and says at every moment whether it is
// connected, so the operator never mistakes a frozen plot for a quiet robot.
import { Backoff, type BackoffOptions } from './backoff';
import { parseLiveMessage, type LiveMessage } from './messages';

/** What the dashboard needs of a WebSocket (the browser's, or a test's fake). */
export interface SocketLike {
  onopen: ((ev: unknown) => void) | null;
  onmessage: ((ev: { data: unknown }) => void) | null;
  onclose: ((ev: { code: number; reason: string }) => void) | null;
  onerror: ((ev: unknown) => void) | null;
  close(code?: number, reason?: string): void;
}

export type SocketFactory = (url: string, protocols: string[]) => SocketLike;

export interface Timers {
  setTimeout(fn: () => void, ms: number): unknown;
  clearTimeout(handle: unknown): void;
  now(): number;
}

export type ConnectionState =
  | { kind: 'connecting'; attempt: number }
  | { kind: 'open'; since: number }
  | { kind: 'waiting'; retryInMs: number; retryAt: number; attempt: number; lastCode: number }
  | { kind: 'stopped' };

export interface LiveClientOptions {
  url: string;
  key: string;
  onMessage: (m: LiveMessage) => void;
  onState: (s: ConnectionState) => void;
  /** Frames that did not parse (counted, and logged by the caller). */
  onBadFrame?: (error: string) => void;
  socketFactory?: SocketFactory;
  timers?: Timers;
  backoff?: Partial<BackoffOptions>;
}

/** The subprotocols a browser offers: the key travels in `bearer.KEY`, never the URL. */
export function liveProtocols(key: string): string[] {
  return ['teslacharge.v1', `bearer.${key}`];
}

/** `ws(s)://host/api/v1/stations/ID/live` for a page served at `location`. */
export function liveUrl(location: { protocol: string; host: string }, stationId: string): string {
  const scheme = location.protocol === 'https:' ? 'wss:' : 'ws:';
  return `${scheme}//${location.host}/api/v1/stations/${encodeURIComponent(stationId)}/live`;
}

const browserTimers: Timers = {
  setTimeout: (fn, ms) => globalThis.setTimeout(fn, ms),
  clearTimeout: (h) => globalThis.clearTimeout(h as ReturnType<typeof setTimeout>),
  now: () => Date.now(),
};

export class LiveClient {
  private readonly opts: LiveClientOptions;
  private readonly factory: SocketFactory;
  private readonly timers: Timers;
  private readonly backoff: Backoff;
  private socket: SocketLike | null = null;
  private retry: unknown = null;
  private stopped = false;
  /** Connections opened (the first is not a reconnect). */
  opened = 0;
  badFrames = 0;

  constructor(opts: LiveClientOptions) {
    this.opts = opts;
    this.factory =
      opts.socketFactory ?? ((url, protocols) => new WebSocket(url, protocols) as unknown as SocketLike);
    this.timers = opts.timers ?? browserTimers;
    this.backoff = new Backoff(opts.backoff);
  }

  start(): void {
    this.stopped = false;
    this.connect();
  }

  /** Closes the socket and stops reconnecting. */
  stop(): void {
    this.stopped = true;
    if (this.retry !== null) this.timers.clearTimeout(this.retry);
    this.retry = null;
    const s = this.socket;
    this.socket = null;
    if (s) {
      s.onclose = null;
      s.onmessage = null;
      s.onerror = null;
      s.onopen = null;
      s.close(1000, 'dashboard closed');
    }
    this.opts.onState({ kind: 'stopped' });
  }

  private connect(): void {
    this.retry = null;
    if (this.stopped) return;
    this.opts.onState({ kind: 'connecting', attempt: this.backoff.attempts + 1 });
    let s: SocketLike;
    try {
      s = this.factory(this.opts.url, liveProtocols(this.opts.key));
    } catch {
      this.scheduleRetry(1006);
      return;
    }
    this.socket = s;
    let proved = false;
    s.onopen = () => {
      this.opened++;
      this.opts.onState({ kind: 'open', since: this.timers.now() });
    };
    s.onmessage = (ev) => {
      if (typeof ev.data !== 'string') return;
      const parsed = parseLiveMessage(ev.data);
      if (!parsed.ok) {
        this.badFrames++;
        this.opts.onBadFrame?.(parsed.error);
        return;
      }
      // A connection that delivered its snapshot works: the next drop retries fast.
      if (!proved) {
        proved = true;
        this.backoff.reset();
      }
      this.opts.onMessage(parsed.message);
    };
    s.onerror = () => {
      // The close event follows and carries the code; nothing to do twice.
    };
    s.onclose = (ev) => {
      if (this.socket !== s) return;
      this.socket = null;
      this.scheduleRetry(ev.code);
    };
  }

  private scheduleRetry(code: number): void {
    if (this.stopped) return;
    const attempt = this.backoff.attempts + 1;
    const delay = this.backoff.next();
    this.opts.onState({
      kind: 'waiting',
      retryInMs: delay,
      retryAt: this.timers.now() + delay,
      attempt,
      lastCode: code,
    });
    this.retry = this.timers.setTimeout(() => this.connect(), delay);
  }
}
