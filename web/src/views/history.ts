// The list of sessions, newest first: filter by state, page through.
import type { App, View } from '../app';
import { fill, h, stateBadge } from '../dom';
import { SESSION_STATES, isSessionState, type SessionList } from '../types';

const PAGE = 20;

export function historyView(app: App, main: HTMLElement, params: URLSearchParams): View {
  const state = params.get('state') ?? '';
  const offset = Math.max(0, Math.trunc(Number(params.get('offset') ?? '0')) || 0);
  const filter = h(
    'select',
    { id: 'state-filter', name: 'state' },
    h('option', { value: '' }, 'any state'),
    SESSION_STATES.map((s) => h('option', { value: s, selected: s === state }, s)),
  );
  const go = (st: string, off: number) => {
    const q = new URLSearchParams();
    if (st) q.set('state', st);
    if (off > 0) q.set('offset', String(off));
    const qs = q.toString();
    location.hash = `#/sessions${qs ? `?${qs}` : ''}`;
  };
  filter.addEventListener('change', () => go(filter.value, 0));
  const body = h('div', { 'aria-live': 'polite' }, h('p', {}, 'Loading…'));
  const prev = h('button', { type: 'button', disabled: offset === 0 }, '← Newer');
  const next = h('button', { type: 'button', disabled: true }, 'Older →');
  prev.addEventListener('click', () => go(state, Math.max(0, offset - PAGE)));
  next.addEventListener('click', () => go(state, offset + PAGE));
  main.append(
    h(
      'section',
      { class: 'card wide' },
      h('h1', {}, 'Sessions'),
      h('div', { class: 'toolbar' }, h('label', { for: 'state-filter' }, 'State '), filter, prev, next),
      body,
    ),
  );
  const q = new URLSearchParams({ limit: String(PAGE), offset: String(offset) });
  if (isSessionState(state)) q.set('state', state);
  if (app.stationId) q.set('station_id', app.stationId);
  let alive = true;
  app
    .api!.get<SessionList>(`/api/v1/sessions?${q.toString()}`)
    .then((list) => {
      if (!alive) return;
      next.disabled = list.sessions.length < PAGE;
      if (list.sessions.length === 0) {
        fill(body, h('p', {}, offset > 0 ? 'No more sessions.' : 'No sessions yet.'));
        return;
      }
      fill(
        body,
        h(
          'table',
          { class: 'list', id: 'sessions-table' },
          h('caption', { class: 'visually-hidden' }, `Sessions ${offset + 1} to ${offset + list.sessions.length}`),
          h('thead', {}, h('tr', {}, ['Created', 'Session', 'Vehicle', 'Station', 'State', 'Why'].map((c) => h('th', { scope: 'col' }, c)))),
          h(
            'tbody',
            {},
            list.sessions.map((s) =>
              h(
                'tr',
                {},
                h('td', {}, new Date(s.created_at_ms).toLocaleString()),
                h('td', {}, h('a', { href: `#/sessions/${s.id}`, class: 'session-id' }, s.id.slice(0, 8))),
                h('td', {}, s.vehicle_id),
                h('td', {}, s.station_id),
                h('td', {}, stateBadge(s.state)),
                h('td', {}, s.failure?.reason ?? ''),
              ),
            ),
          ),
        ),
      );
    })
    .catch((e: unknown) => {
      if (alive) fill(body, h('p', { class: 'error', role: 'alert' }, e instanceof Error ? e.message : String(e)));
    });
  return {
    unmount() {
      alive = false;
    },
  };
}
