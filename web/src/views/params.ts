// Controller parameter sets with their provenance; a calibration from an uploaded
// Table I or recordings, with the derived M, D, K beside the paper's.
import type { App, View } from '../app';
import { ApiError } from '../api';
import { fill, h } from '../dom';
import type { CalibrationResult, ControllerParams, ParamsReport } from '../types';
import { fmt } from '../units';

// The paper's units: rotations per N of lateral force in N/rad (N·s/rad, N·s²/rad), the
// insertion axis per millimetre (N/mm, N·s/mm, N·s²/mm) as in its Table III.
const AXES = [
  { key: 'rot_x', label: 'θx (driven by Fy)', scale: 1, unit: ['N/rad', 'N·s/rad', 'N·s²/rad'] },
  { key: 'rot_y', label: 'θy (driven by Fx)', scale: 1, unit: ['N/rad', 'N·s/rad', 'N·s²/rad'] },
  { key: 'z', label: 'z (insertion)', scale: 1e-3, unit: ['N/mm', 'N·s/mm', 'N·s²/mm'] },
] as const;

function reportTable(id: string, caption: string, reports: [string, ParamsReport][]): HTMLTableElement {
  const head = h('tr', {}, h('th', { scope: 'col' }, 'Axis'), h('th', { scope: 'col' }, 'Quantity'), reports.map(([name]) => h('th', { scope: 'col' }, name)));
  const rows: HTMLTableRowElement[] = [];
  for (const axis of AXES) {
    (['k', 'd', 'm'] as const).forEach((q, i) => {
      rows.push(
        h(
          'tr',
          {},
          i === 0 ? h('th', { scope: 'row', rowspan: 3 }, axis.label) : null,
          h('td', {}, `${q.toUpperCase()} (${axis.unit[i] ?? ''})`),
          reports.map(([, r]) => h('td', { class: 'num' }, fmt(r[axis.key][q] * axis.scale, 4))),
        ),
      );
    });
  }
  rows.push(h('tr', {}, h('th', { scope: 'row' }, 'F_ref'), h('td', {}, 'N'), reports.map(([, r]) => h('td', { class: 'num' }, fmt(r.f_ref_n, 2)))));
  rows.push(h('tr', {}, h('th', { scope: 'row' }, 'ω_n, ζ, t_s'), h('td', {}, 'rad/s, –, s'), reports.map(([, r]) => h('td', { class: 'num' }, `${fmt(r.omega_n_rad_s, 2)}, ${fmt(r.zeta, 2)}, ${fmt(r.settle_time_s, 3)}`))));
  return h('table', { class: 'list params', id }, h('caption', {}, caption), h('thead', {}, head), h('tbody', {}, rows));
}

export function paramsView(app: App, main: HTMLElement): View {
  const sets = h('section', { class: 'card wide', 'aria-labelledby': 'sets-title' }, h('h1', { id: 'sets-title' }, 'Controller parameters'), h('p', {}, 'Loading…'));
  const calib = h('section', { class: 'card wide', 'aria-labelledby': 'calib-title' });
  const result = h('div', { id: 'calibration-result', 'aria-live': 'polite' });
  main.append(sets, calib);
  let alive = true;

  const load = () =>
    app
      .api!.get<ControllerParams>('/api/v1/controller/params')
      .then((p) => {
        if (!alive) return;
        fill(
          sets,
          h('h1', { id: 'sets-title' }, 'Controller parameters'),
          h('p', {}, p.active_id === null ? 'In use: the paper’s defaults (no stored set is active).' : `In use: set #${p.active_id}. The next session uses the active set; one under way keeps its own.`),
          h(
            'table',
            { class: 'list', id: 'param-sets' },
            h('thead', {}, h('tr', {}, ['#', 'Name', 'Provenance', 'Created', 'F_ref (N)', ''].map((c) => h('th', { scope: 'col' }, c)))),
            h(
              'tbody',
              {},
              p.sets.map((s) => {
                const use = h('button', { type: 'button', disabled: s.active }, s.active ? 'active' : 'Use for the next session');
                use.addEventListener('click', () => {
                  use.disabled = true;
                  void app
                    .api!.put('/api/v1/controller/params', { id: s.id })
                    .then(() => Promise.all([load(), app.loadReference(), app.refreshStatus()]))
                    .catch((e: unknown) => app.say(e instanceof Error ? e.message : String(e), 'error'));
                });
                return h(
                  'tr',
                  {},
                  h('td', {}, String(s.id)),
                  h('td', {}, s.name),
                  h('td', {}, s.provenance),
                  h('td', {}, new Date(s.created_at).toLocaleString()),
                  h('td', { class: 'num' }, fmt(s.config.params?.f_ref_n, 2)),
                  h('td', {}, use),
                );
              }),
            ),
          ),
          reportTable('paper-params', 'The paper’s parameters (Tables II and III)', [['paper', p.paper_default.params]]),
        );
      })
      .catch((e: unknown) => {
        if (!alive) return;
        const text = e instanceof ApiError && e.status === 403 ? 'Only an operator key may see the parameters.' : e instanceof Error ? e.message : String(e);
        fill(sets, h('h1', { id: 'sets-title' }, 'Controller parameters'), h('p', { class: 'error', role: 'alert' }, text));
      });
  void load();

  const error = h('p', { class: 'error', role: 'alert', hidden: true });
  const submit = h('button', { type: 'submit', class: 'primary' }, 'Calibrate');
  const form = h(
    'form',
    { id: 'calibration-form' },
    h('div', { class: 'field' }, h('label', { for: 'cal-name' }, 'Name of the new set'), h('input', { id: 'cal-name', name: 'name', required: true, maxlength: '100', value: 'calibration' })),
    h(
      'fieldset',
      {},
      h('legend', {}, 'Input'),
      h('label', {}, h('input', { type: 'radio', name: 'kind', value: 'table1', checked: true }), ' a Table I CSV (quantity,mean,max,std,unit)'),
      h('label', {}, h('input', { type: 'radio', name: 'kind', value: 'recordings' }), ' recordings, one CSV per participant'),
    ),
    h('div', { class: 'field' }, h('label', { for: 'cal-files' }, 'CSV file(s)'), h('input', { id: 'cal-files', name: 'files', type: 'file', accept: '.csv,text/csv', multiple: true, required: true })),
    h(
      'div',
      { class: 'fields' },
      h('div', { class: 'field' }, h('label', { for: 'cal-ts' }, 'Settling time t_s (s)'), h('input', { id: 'cal-ts', name: 'settle_time_s', type: 'number', step: 'any', value: '0.2' })),
      h('div', { class: 'field' }, h('label', { for: 'cal-zeta' }, 'Damping ratio ζ'), h('input', { id: 'cal-zeta', name: 'zeta', type: 'number', step: 'any', value: '1' })),
      h('div', { class: 'field' }, h('label', { for: 'cal-depth' }, 'Socket depth (mm)'), h('input', { id: 'cal-depth', name: 'depth_mm', type: 'number', step: 'any', value: '34.8' })),
      h(
        'div',
        { class: 'field' },
        h('label', { for: 'cal-rule' }, 'Settle rule'),
        h('select', { id: 'cal-rule', name: 'settle_rule' }, h('option', { value: 'paper' }, 'paper: ω_n = 4/(ζ t_s)'), h('option', { value: 'exact' }, 'exact 2 % settling')),
      ),
      h('div', { class: 'field' }, h('label', { for: 'cal-stat' }, 'Statistic'), h('select', { id: 'cal-stat', name: 'statistic' }, h('option', { value: 'mean' }, 'mean'), h('option', { value: 'max' }, 'max'))),
    ),
    h('label', {}, h('input', { type: 'checkbox', name: 'activate' }), ' make it active for the next session'),
    error,
    submit,
  );
  form.addEventListener('submit', (ev) => {
    ev.preventDefault();
    const f = new FormData(form);
    const files = (form.querySelector('#cal-files') as HTMLInputElement).files;
    if (!files || files.length === 0) return;
    submit.disabled = true;
    error.hidden = true;
    void Promise.all(Array.from(files, async (file) => ({ name: file.name, csv: await file.text() })))
      .then((texts) => {
        const body: Record<string, unknown> = {
          name: String(f.get('name') ?? ''),
          settle_time_s: Number(f.get('settle_time_s')),
          zeta: Number(f.get('zeta')),
          depth_mm: Number(f.get('depth_mm')),
          settle_rule: f.get('settle_rule'),
          statistic: f.get('statistic'),
          activate: f.get('activate') === 'on',
        };
        if (f.get('kind') === 'table1') body.table1_csv = texts[0]?.csv ?? '';
        else body.recordings = texts;
        return app.api!.post<CalibrationResult>('/api/v1/calibrations', body);
      })
      .then((r) => {
        if (!alive) return;
        fill(
          result,
          h('p', {}, `Stored as set #${r.parameter_set.id} “${r.parameter_set.name}”${r.parameter_set.active ? ', now active' : ''}. Its step response really settles (2 %) in ${fmt(r.true_settle_time_s, 3)} s.`),
          reportTable('calibration-table', 'Derived beside the paper’s', [
            ['derived', r.derived],
            ['paper', r.paper],
          ]),
        );
        void load();
        void app.loadReference();
      })
      .catch((e: unknown) => {
        error.hidden = false;
        error.textContent = e instanceof Error ? e.message : String(e);
      })
      .finally(() => {
        submit.disabled = false;
      });
  });
  fill(calib, h('h2', { id: 'calib-title' }, 'Calibrate from human haptic data'), form, result);

  return {
    unmount() {
      alive = false;
    },
  };
}
