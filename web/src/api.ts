// REST calls with the operator's key as a Bearer token; every error comes back as the
// service's problem+json, turned into a sentence the page can show as it is.
import type { Problem } from './types';

export class ApiError extends Error {
  readonly status: number;
  readonly problem: Problem;

  constructor(status: number, problem: Problem) {
    super(describeProblem(status, problem));
    this.status = status;
    this.problem = problem;
  }
}

export function describeProblem(status: number, p: Problem): string {
  const title = p.title ?? `HTTP ${status}`;
  const field = p.field ? ` (${p.field})` : '';
  return p.detail ? `${title}${field}: ${p.detail}` : `${title}${field}`;
}

/** Where the key lives: this tab's session only, so closing the browser logs out. */
const KEY_STORAGE = 'teslacharge.api_key';

export function storedKey(): string | null {
  try {
    return sessionStorage.getItem(KEY_STORAGE);
  } catch {
    return null;
  }
}

export function storeKey(key: string | null): void {
  try {
    if (key === null) sessionStorage.removeItem(KEY_STORAGE);
    else sessionStorage.setItem(KEY_STORAGE, key);
  } catch {
    // Storage refused (private mode): the key stays in memory for this page only.
  }
}

export class Api {
  readonly key: string;
  private readonly onUnauthorized: () => void;

  constructor(key: string, onUnauthorized: () => void) {
    this.key = key;
    this.onUnauthorized = onUnauthorized;
  }

  private async request(method: string, path: string, body?: unknown): Promise<Response> {
    const headers: Record<string, string> = { authorization: `Bearer ${this.key}` };
    if (body !== undefined) headers['content-type'] = 'application/json';
    let res: Response;
    try {
      res = await fetch(path, {
        method,
        headers,
        body: body === undefined ? null : JSON.stringify(body),
        cache: 'no-store',
      });
    } catch (e) {
      throw new ApiError(0, {
        title: 'The station does not answer',
        detail: e instanceof Error ? e.message : String(e),
      });
    }
    if (res.ok) return res;
    let problem: Problem = {};
    try {
      problem = (await res.json()) as Problem;
    } catch {
      problem = { title: res.statusText || `HTTP ${res.status}` };
    }
    if (res.status === 401) this.onUnauthorized();
    throw new ApiError(res.status, problem);
  }

  async get<T>(path: string): Promise<T> {
    return (await (await this.request('GET', path)).json()) as T;
  }

  async post<T>(path: string, body?: unknown): Promise<T> {
    return (await (await this.request('POST', path, body ?? {})).json()) as T;
  }

  async put<T>(path: string, body: unknown): Promise<T> {
    return (await (await this.request('PUT', path, body)).json()) as T;
  }

  async blob(path: string): Promise<Blob> {
    return (await this.request('GET', path)).blob();
  }
}

/** Checks a key before the dashboard keeps it: any key may list the stations. */
export async function checkKey(key: string): Promise<'ok' | 'rejected' | string> {
  try {
    const res = await fetch('/api/v1/stations', {
      headers: { authorization: `Bearer ${key}` },
      cache: 'no-store',
    });
    if (res.ok) return 'ok';
    if (res.status === 401) return 'rejected';
    return `The station answered HTTP ${res.status}.`;
  } catch (e) {
    return `The station does not answer: ${e instanceof Error ? e.message : String(e)}`;
  }
}
