import { describe, expect, it } from 'vitest';
import { LiveClient, liveProtocols, liveUrl, type ConnectionState, type SocketLike, type Timers } from '../src/live';
import type { LiveMessage } from '../src/messages';

class FakeSocket implements SocketLike {
  onopen: SocketLike['onopen'] = null;
  onmessage: SocketLike['onmessage'] = null;
  onclose: SocketLike['onclose'] = null;
  onerror: SocketLike['onerror'] = null;
  closed = false;
  constructor(
    readonly url: string,
    readonly protocols: string[],
  ) {}
  close(): void {
    this.closed = true;
  }
  open(): void {
    this.onopen?.({});
  }
  send(m: unknown): void {
    this.onmessage?.({ data: typeof m === 'string' ? m : JSON.stringify(m) });
  }
  drop(code = 1006): void {
    this.onclose?.({ code, reason: '' });
  }
}

/** Timers the test advances by hand. */
class FakeTimers implements Timers {
  t = 0;
  private queue: { at: number; fn: () => void; id: number }[] = [];
  private nextId = 1;
  setTimeout(fn: () => void, ms: number): unknown {
    const id = this.nextId++;
    this.queue.push({ at: this.t + ms, fn, id });
    return id;
  }
  clearTimeout(handle: unknown): void {
    this.queue = this.queue.filter((q) => q.id !== handle);
  }
  now(): number {
    return this.t;
  }
  advance(ms: number): void {
    const until = this.t + ms;
    for (;;) {
      this.queue.sort((a, b) => a.at - b.at);
      const next = this.queue[0];
      if (!next || next.at > until) break;
      this.queue.shift();
      this.t = next.at;
      next.fn();
    }
    this.t = until;
  }
  get pending(): number {
    return this.queue.length;
  }
}

const SNAPSHOT = { type: 'state', snapshot: true, station: { healthy: true, queued: 0 }, session: null };

function setup() {
  const sockets: FakeSocket[] = [];
  const states: ConnectionState[] = [];
  const messages: LiveMessage[] = [];
  const bad: string[] = [];
  const timers = new FakeTimers();
  const client = new LiveClient({
    url: 'ws://station/api/v1/stations/sim-1/live',
    key: 'tck_secret',
    onMessage: (m) => messages.push(m),
    onState: (s) => states.push(s),
    onBadFrame: (e) => bad.push(e),
    socketFactory: (url, protocols) => {
      const s = new FakeSocket(url, protocols);
      sockets.push(s);
      return s;
    },
    timers,
    backoff: { initialMs: 500, maxMs: 4000, jitter: 0, random: () => 0.5 },
  });
  return { sockets, states, messages, bad, timers, client };
}

describe('LiveClient', () => {
  it('offers the key as a subprotocol, never in the URL', () => {
    const { sockets, client } = setup();
    client.start();
    expect(sockets[0]?.protocols).toEqual(['teslacharge.v1', 'bearer.tck_secret']);
    expect(sockets[0]?.url).not.toContain('tck_secret');
    expect(liveProtocols('k')).toEqual(['teslacharge.v1', 'bearer.k']);
  });

  it('builds ws: and wss: URLs from the page location', () => {
    expect(liveUrl({ protocol: 'http:', host: '127.0.0.1:8080' }, 'sim-1')).toBe('ws://127.0.0.1:8080/api/v1/stations/sim-1/live');
    expect(liveUrl({ protocol: 'https:', host: 'bay.example' }, 'a b')).toBe('wss://bay.example/api/v1/stations/a%20b/live');
  });

  it('reconnects with growing delays while the station is away', () => {
    const { sockets, states, timers, client } = setup();
    client.start();
    sockets[0]?.drop();
    expect(states.at(-1)).toMatchObject({ kind: 'waiting', retryInMs: 500, attempt: 1, lastCode: 1006 });
    timers.advance(499);
    expect(sockets).toHaveLength(1);
    timers.advance(1);
    expect(sockets).toHaveLength(2);
    expect(states.at(-1)).toMatchObject({ kind: 'connecting', attempt: 2 });
    sockets[1]?.drop();
    expect(states.at(-1)).toMatchObject({ kind: 'waiting', retryInMs: 1000 });
    timers.advance(1000);
    sockets[2]?.drop();
    timers.advance(2000);
    sockets[3]?.drop();
    timers.advance(4000);
    sockets[4]?.drop();
    // Capped at the maximum.
    expect(states.at(-1)).toMatchObject({ kind: 'waiting', retryInMs: 4000 });
  });

  it('a connection that delivered its snapshot resets the backoff', () => {
    const { sockets, states, timers, client, messages } = setup();
    client.start();
    sockets[0]?.drop();
    timers.advance(500);
    sockets[1]?.drop();
    timers.advance(1000);
    const s = sockets[2] as FakeSocket;
    s.open();
    expect(states.at(-1)?.kind).toBe('open');
    s.send(SNAPSHOT);
    expect(messages[0]?.type).toBe('snapshot');
    s.drop();
    expect(states.at(-1)).toMatchObject({ kind: 'waiting', retryInMs: 500 });
    expect(client.opened).toBe(1);
  });

  it('skips frames that do not parse and keeps going', () => {
    const { sockets, client, messages, bad } = setup();
    client.start();
    const s = sockets[0] as FakeSocket;
    s.open();
    s.send('{not json');
    s.send({ type: 'sample', session_id: 'x' });
    s.send({ type: 'lagged', missed: 7 });
    expect(bad).toHaveLength(2);
    expect(client.badFrames).toBe(2);
    expect(messages).toEqual([{ type: 'lagged', missed: 7 }]);
  });

  it('stop closes the socket and cancels a pending retry', () => {
    const { sockets, states, timers, client } = setup();
    client.start();
    sockets[0]?.drop();
    expect(timers.pending).toBe(1);
    client.stop();
    expect(timers.pending).toBe(0);
    expect(states.at(-1)).toEqual({ kind: 'stopped' });
    timers.advance(60_000);
    expect(sockets).toHaveLength(1);
    client.start();
    (sockets[1] as FakeSocket).open();
    client.stop();
    expect(sockets[1]?.closed).toBe(true);
    // A close event after stop does not schedule anything.
    sockets[1]?.drop();
    expect(timers.pending).toBe(0);
  });

  it('a socket constructor that throws is retried like a dropped one', () => {
    const timers = new FakeTimers();
    let calls = 0;
    const states: ConnectionState[] = [];
    const client = new LiveClient({
      url: 'ws://x',
      key: 'k',
      onMessage: () => {},
      onState: (s) => states.push(s),
      socketFactory: () => {
        calls++;
        throw new Error('refused');
      },
      timers,
      backoff: { jitter: 0 },
    });
    client.start();
    expect(states.at(-1)?.kind).toBe('waiting');
    timers.advance(500);
    expect(calls).toBe(2);
    client.stop();
  });
});
