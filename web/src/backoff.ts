/**
 * Reconnect delays: exponential from `initialMs`, doubling to `maxMs`, with ±`jitter`
 * so that many dashboards do not all come back in the same instant after a restart.
 * `reset()` once a connection has proved itself (it delivered its first message), so
 * a long-lived connection that drops reconnects quickly again.
 */
export interface BackoffOptions {
  initialMs: number;
  maxMs: number;
  factor: number;
  /** Fraction of the delay, 0 to 1: the delay is drawn from [d·(1−j), d·(1+j)]. */
  jitter: number;
  /** Uniform in [0, 1); injectable for tests. */
  random: () => number;
}

export const DEFAULT_BACKOFF: BackoffOptions = {
  initialMs: 500,
  maxMs: 10_000,
  factor: 2,
  jitter: 0.2,
  random: Math.random,
};

export class Backoff {
  private readonly opts: BackoffOptions;
  private attempt = 0;

  constructor(opts: Partial<BackoffOptions> = {}) {
    this.opts = { ...DEFAULT_BACKOFF, ...opts };
  }

  /** Failed attempts since the last reset. */
  get attempts(): number {
    return this.attempt;
  }

  /** The delay before the next attempt, and counts one attempt. */
  next(): number {
    const { initialMs, maxMs, factor, jitter, random } = this.opts;
    const base = Math.min(maxMs, initialMs * factor ** this.attempt);
    this.attempt++;
    const spread = base * jitter * (2 * random() - 1);
    return Math.max(0, Math.round(Math.min(maxMs * (1 + jitter), base + spread)));
  }

  reset(): void {
    this.attempt = 0;
  }
}
