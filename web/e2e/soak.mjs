// A long live stream, measured: the dashboard's redraw rate (requestAnimationFrame
// frames and plot redraws per second, from window.__dashboardStats) and its JS heap
// (CDP Runtime.getHeapUsage after a forced GC) while simulated charges follow one
// another. Not part of the test suite (it runs for SOAK_S seconds, default 600); run by
// hand:
//
//   cargo build --release
//   cd web && SOAK_BIN=../target/release/teslacharge SOAK_S=600 node e2e/soak.mjs
//
// It starts `teslacharge serve --sim` on a fresh database (or uses DASHBOARD_URL and
// DASHBOARD_KEY), logs in through the form, keeps the station busy through the REST API
// (samples only flow while the arm plugs in and out, so charges are queued back to
// back, each the `demo` car to a 1 Wh target: charging is over in a moment), and writes
// soak.json to DASHBOARD_ARTIFACTS.
import { spawn } from 'node:child_process';
import { mkdirSync, mkdtempSync, rmSync, writeFileSync } from 'node:fs';
import { setPriority, tmpdir } from 'node:os';
import { join } from 'node:path';
import { createInterface } from 'node:readline';
import { chromium } from 'playwright-core';

const SOAK_S = Number(process.env.SOAK_S ?? 600);
const OUT = process.env.DASHBOARD_ARTIFACTS ?? join(process.cwd(), '../target/dashboard-artifacts');
mkdirSync(OUT, { recursive: true });
const work = mkdtempSync(join(tmpdir(), 'teslacharge-soak-'));

let url = process.env.DASHBOARD_URL;
let key = process.env.DASHBOARD_KEY;
let server = null;
const bin = process.env.SOAK_BIN ?? '../target/release/teslacharge';
const db = join(work, 'soak.db');
/** Starts the service (again, on the same database and port after a restart). */
const startServer = async (listen) => {
  server = spawn(bin, ['serve', '--sim', '--listen', listen, '--db', db], {
    stdio: ['ignore', 'pipe', 'inherit'],
    // The service refuses TESLACHARGE_ variables it does not know: pass none of ours.
    env: { ...Object.fromEntries(Object.entries(process.env).filter(([k]) => !k.startsWith('TESLACHARGE_'))), RUST_LOG: 'warn' },
  });
  const line = await new Promise((resolve, reject) => {
    const t = setTimeout(() => reject(new Error('serve printed nothing in 60 s')), 60_000);
    createInterface({ input: server.stdout }).once('line', (l) => {
      clearTimeout(t);
      resolve(l);
    });
  });
  return JSON.parse(line);
};
const stopServer = async () => {
  const exited = new Promise((r) => server.once('exit', r));
  server.kill('SIGTERM');
  await exited;
};
const managed = !url;
if (managed) {
  const ready = await startServer('127.0.0.1:0');
  url = ready.url;
  key = ready.operator_key;
}
const auth = { authorization: `Bearer ${key}`, 'content-type': 'application/json' };
const api = async (method, path, body) => {
  const r = await fetch(`${url}${path}`, { method, headers: auth, body: body ? JSON.stringify(body) : undefined });
  return { status: r.status, json: await r.json().catch(() => null) };
};

// As in dashboard.mjs: the browser yields to the simulated station's wall-clock loops.
try {
  setPriority(10);
} catch {
  // Not permitted: run at the normal priority.
}
const context = await chromium.launchPersistentContext(join(work, 'profile'), {
  executablePath: process.env.CHROMIUM ?? '/usr/bin/chromium',
  headless: true,
  args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-background-networking', '--disable-component-update', '--no-first-run', '--disable-quic', '--disable-sync'],
  viewport: { width: 1280, height: 900 },
});
const page = context.pages()[0] ?? (await context.newPage());
const cdp = await context.newCDPSession(page);
await page.goto(url);
await page.locator('input[name="api_key"]').fill(key);
await page.locator('form button[type="submit"]').click();
await page.waitForFunction(() => /^yes/.test(document.querySelector('#healthy')?.textContent ?? ''), null, { timeout: 60_000 });
const station = (await api('GET', '/api/v1/stations/sim-1')).json;
const body = (seed) => ({
  station_id: 'sim-1',
  vehicle_id: `soak-${seed}`,
  socket_pose: station.bay.socket_pose,
  scenario: { angle_x_deg: 4, angle_y_deg: -3, yaw_deg: 1, offset_mm: [1, -1], seed, car: 'demo' },
  target: { energy_wh: 1 },
});

const heap = async () => {
  await cdp.send('HeapProfiler.collectGarbage');
  const h = await cdp.send('Runtime.getHeapUsage');
  return h.usedSize;
};

const samples = [];
let seed = 1;
let sessions = 0;
const start = Date.now();
let lastStats = await page.evaluate(() => ({ ...window.__dashboardStats }));
let nextHeapAt = 0;
console.log(`soak: ${SOAK_S} s against ${url}`);
const outcomes = {};
const seen = new Set();
let stuck = 0;
let restarts = 0;
while (Date.now() - start < SOAK_S * 1000) {
  const st = (await api('GET', '/api/v1/stations/sim-1').catch(() => ({ json: null }))).json?.status;
  if (st?.locked_by) {
    // A session that failed mid-insertion (the simulated sensor goes stale when the
    // machine is loaded) locks the station, as it should: acknowledge, as an operator.
    await api('POST', '/api/v1/stations/sim-1/ack');
  } else if (st && st.queued < 1) {
    const r = await api('POST', '/api/v1/sessions', body(seed++));
    if (r.status === 201) sessions++;
  }
  const recent = (await api('GET', '/api/v1/sessions?limit=5').catch(() => ({ json: null }))).json?.sessions ?? [];
  for (const x of recent) {
    if (['completed', 'failed', 'aborted', 'interrupted'].includes(x.state) && !seen.has(x.id)) {
      seen.add(x.id);
      const k = x.failure ? `${x.state}:${x.failure.reason}` : x.state;
      outcomes[k] = (outcomes[k] ?? 0) + 1;
      stuck = x.failure?.reason === 'bay_not_clear' ? stuck + 1 : 0;
    }
  }
  if (stuck >= 2 && managed) {
    // The arm was left in the simulated socket by a failed plug-in, and the simulator
    // refuses to park another car: restart the service on the same database and port
    // (the page's live stream reconnects by itself).
    const listen = new globalThis.URL(url).host;
    await stopServer();
    await startServer(listen);
    restarts++;
    stuck = 0;
    console.log(`restarted the service (${restarts})`);
  }
  await new Promise((r) => setTimeout(r, 1000));
  const s = await page.evaluate(() => ({ ...window.__dashboardStats }));
  const elapsed = (Date.now() - start) / 1000;
  const row = {
    t_s: Math.round(elapsed),
    fps: s.fps,
    redraws_per_s: s.redrawsPerS,
    samples_per_s: s.samples - lastStats.samples,
    live_points: s.livePoints,
    connection: s.connection,
  };
  if (elapsed >= nextHeapAt) {
    // A forced GC every 30 s, not every second: it pauses the page.
    row.heap_bytes = await heap();
    nextHeapAt = elapsed + 30;
    console.log(JSON.stringify(row));
  }
  samples.push(row);
  lastStats = s;
}

const streaming = samples.filter((r) => r.samples_per_s > 20);
const sorted = (xs) => [...xs].sort((a, b) => a - b);
const pct = (xs, p) => sorted(xs)[Math.min(xs.length - 1, Math.floor(p * xs.length))];
const heaps = samples.filter((r) => r.heap_bytes !== undefined).map((r) => r.heap_bytes);
const final = await page.evaluate(() => ({ ...window.__dashboardStats }));
const report = {
  duration_s: SOAK_S,
  sessions_started: sessions,
  outcomes,
  service_restarts: restarts,
  samples_received: final.samples,
  connections: final.connections,
  lagged: final.lagged,
  seconds_streaming: streaming.length,
  streaming_fps: { min: pct(streaming.map((r) => r.fps), 0), p5: pct(streaming.map((r) => r.fps), 0.05), median: pct(streaming.map((r) => r.fps), 0.5) },
  streaming_redraws_per_s: {
    min: pct(streaming.map((r) => r.redraws_per_s), 0),
    p5: pct(streaming.map((r) => r.redraws_per_s), 0.05),
    median: pct(streaming.map((r) => r.redraws_per_s), 0.5),
  },
  samples_per_s_median: pct(streaming.map((r) => r.samples_per_s), 0.5),
  heap_bytes: { first: heaps[0], after_60s: heaps[2], last: heaps.at(-1), max: Math.max(...heaps), min: Math.min(...heaps) },
  heap_series: heaps,
};
writeFileSync(join(OUT, 'soak.json'), `${JSON.stringify({ report, samples }, null, 2)}\n`);
console.log(JSON.stringify(report, null, 2));
await context.close();
if (server) await stopServer();
rmSync(work, { recursive: true, force: true });
