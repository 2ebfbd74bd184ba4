// The dashboard in a real headless Chromium against a real `teslacharge serve --sim`
// (started by tests/station/dashboard.rs, which passes its address and key):
// a wrong key is refused plainly; the right one logs in; a simulated charge (the `demo`
// car, to a 1 Wh target) streams into the plots and reaches `completed`; its session page
// says the charge reached its target, replays the telemetry and downloads the CSV; a
// second charge (a `compact` car at 20 %, no target: hours of charging) is e-stopped
// to `aborted` and the locked station is acknowledged. Every wait is bounded;
// screenshots go to DASHBOARD_ARTIFACTS.
import { mkdirSync, readFileSync, rmSync, writeFileSync } from 'node:fs';
import { setPriority, tmpdir } from 'node:os';
import { join } from 'node:path';
import { chromium } from 'playwright-core';

const URL = process.env.DASHBOARD_URL;
const KEY = process.env.DASHBOARD_KEY;
const OUT = process.env.DASHBOARD_ARTIFACTS ?? join(process.cwd(), 'e2e-artifacts');
const CHROMIUM = process.env.CHROMIUM ?? '/usr/bin/chromium';
if (!URL || !KEY) {
  console.error('DASHBOARD_URL and DASHBOARD_KEY must be set (tests/station/dashboard.rs sets them)');
  process.exit(2);
}
mkdirSync(OUT, { recursive: true });
rmSync(join(OUT, 'failure.png'), { force: true });
const profile = process.env.DASHBOARD_PROFILE ?? join(tmpdir(), `teslacharge-e2e-${process.pid}`);
rmSync(profile, { recursive: true, force: true });

/** Each step's bound; the charges themselves take a few seconds of simulated motion. */
const STEP_MS = 30_000;
const CHARGE_MS = 120_000;

const t0 = Date.now();
const log = (...a) => console.log(`[${((Date.now() - t0) / 1000).toFixed(1)} s]`, ...a);

// The simulated station's loops run on the wall clock (its sensor stream is stale after
// 30 ms without a frame); a browser rendering at 60 frames/s on a small CI machine must
// not starve them. Chromium inherits this niceness.
try {
  setPriority(10);
} catch {
  // Not permitted: run at the normal priority.
}

const context = await chromium.launchPersistentContext(profile, {
  executablePath: CHROMIUM,
  headless: true,
  // A fresh profile (the user-data-dir above) and nothing that talks to the internet.
  args: [
    '--headless',
    '--no-sandbox',
    '--disable-gpu',
    '--disable-background-networking',
    '--disable-component-update',
    '--no-first-run',
    '--disable-quic',
    '--disable-sync',
  ],
  viewport: { width: 1280, height: 900 },
  acceptDownloads: true,
});

const problems = [];
let page;
try {
  page = context.pages()[0] ?? (await context.newPage());
  page.setDefaultTimeout(STEP_MS);
  page.on('pageerror', (e) => problems.push(`page error: ${e.message}`));
  // The wrong key's check is a 401 that Chromium logs as a failed resource load: expected
  // until the right key is in.
  let loggedIn = false;
  page.on('console', (m) => {
    if (m.type() !== 'error') return;
    if (!loggedIn && /status of 401/.test(m.text())) return;
    problems.push(`console error: ${m.text()}`);
  });
  // Nothing may leave the station: every request goes to the service under test.
  page.on('request', (r) => {
    const u = r.url();
    if (!u.startsWith(URL) && !u.startsWith(URL.replace('http:', 'ws:')) && !u.startsWith('data:') && !u.startsWith('blob:')) {
      problems.push(`request outside the station: ${u}`);
    }
  });

  const text = (sel) => page.locator(sel).first().textContent({ timeout: STEP_MS });
  /** Waits until the element's text matches. */
  const waitText = async (sel, re, timeout = STEP_MS) => {
    await page.waitForFunction(
      ([s, src]) => new RegExp(src).test(document.querySelector(s)?.textContent ?? ''),
      [sel, re.source],
      { timeout, polling: 100 },
    );
  };
  const stats = () => page.evaluate(() => ({ ...window.__dashboardStats }));

  // ---- a wrong key --------------------------------------------------------------------
  log('open', URL);
  await page.goto(URL, { waitUntil: 'load' });
  await page.locator('input[name="api_key"]').fill('tck_not-a-key');
  await page.locator('form button[type="submit"]').click();
  await waitText('#login-error', /not accepted/);
  log('wrong key:', await text('#login-error'));
  if (await page.locator('#estop').count()) throw new Error('a wrong key got past the login');

  // ---- the right key ------------------------------------------------------------------
  await page.locator('input[name="api_key"]').fill(KEY);
  await page.locator('form button[type="submit"]').click();
  await page.locator('#estop').waitFor({ state: 'visible' });
  loggedIn = true;
  await waitText('#connection', /connected/);
  const stored = await page.evaluate(() => sessionStorage.getItem('teslacharge.api_key'));
  if (stored !== KEY) throw new Error('the key is not in sessionStorage');
  // The simulated station connects through the real drivers.
  await waitText('#healthy', /^yes/, 60_000);
  log('logged in; station healthy');

  // ---- a charge, live -----------------------------------------------------------------
  // The simulated station runs on the wall clock: on a loaded machine a session can fail
  // in the service (e.g. `ft_fault`, a sensor frame late while zeroing). That is not the
  // dashboard's doing; the dashboard must show it, and the test tries again.
  const ATTEMPTS = 5;
  const currentId = () => page.evaluate(() => document.querySelector('#session-link')?.getAttribute('href')?.split('/').pop() ?? null);
  /** After a failed session: a lock is acknowledged, as an operator would. */
  const recover = async () => {
    await page.waitForTimeout(1000);
    if (await page.locator('#lock').count()) {
      await page.locator('#ack').click();
      await page.locator('#lock').waitFor({ state: 'detached', timeout: STEP_MS });
      log('acknowledged the lock the failed session left');
    }
  };
  /**
   * Starts a simulated session from the form: `car` a profile (demo, compact, city,
   * large), `socPct` its state of charge on arrival, `targetWh` where charging ends
   * (Wh), or `null` for no target: until the car is full or the session is stopped.
   */
  const startCharge = async ({ car, socPct = 50, targetWh }) => {
    const previous = await currentId();
    await page.locator('#start-car').selectOption(car);
    await page.locator('#start-soc_pct').fill(String(socPct));
    await page.locator('#start-target_energy_wh').fill(targetWh === null ? '' : String(targetWh));
    await page.locator('#start-session').click();
    // The new session is on the page (it may already have moved on, or failed), or the
    // form says why not.
    await page.waitForFunction(
      (prev) => {
        const id = document.querySelector('#session-link')?.getAttribute('href')?.split('/').pop();
        const err = document.querySelector('#start-error');
        return (id && id !== prev) || (err && !err.hidden);
      },
      previous,
      { timeout: STEP_MS, polling: 50 },
    );
    const err = page.locator('#start-error');
    if (await err.isVisible()) throw new Error(`the start form says: ${await err.textContent()}`);
    return currentId();
  };
  const failedWhy = async () => (await page.locator('#session-state').textContent()) === 'failed' ? await page.locator('#session-card-why').textContent() : null;
  let sessionId;
  let streaming;
  for (let attempt = 1; ; attempt++) {
    // Counted in samples received, which only grow: after a failed attempt the plots
    // still hold that session's points until the new session's first sample.
    const samplesBefore = (await stats()).samples;
    // The demo car (a 10 Wh pack) to 1 Wh: charging takes a moment, and ends on the target.
    sessionId = await startCharge({ car: 'demo', socPct: 50, targetWh: 1 });
    log('session', sessionId);
    await page.waitForFunction(
      (n) => window.__dashboardStats.samples > n + 50 || /failed/.test(document.querySelector('#session-state')?.textContent ?? ''),
      samplesBefore,
      { timeout: CHARGE_MS, polling: 100 },
    );
    const why = await failedWhy();
    if (why !== null) {
      log(`attempt ${attempt}: the session failed in the service (${why}); the page shows it`);
      if (attempt >= ATTEMPTS) throw new Error(`${ATTEMPTS} sessions failed: ${why}`);
      await recover();
      continue;
    }
    const a = await stats();
    const ta = Date.now();
    if (a.samples <= samplesBefore) throw new Error('no samples');
    await page.waitForFunction((n) => window.__dashboardStats.livePoints > n + 20, a.livePoints, { timeout: STEP_MS, polling: 50 });
    await page.waitForTimeout(500);
    const b = await stats();
    const dt = (Date.now() - ta) / 1000;
    streaming = {
      fps: Math.round((b.frames - a.frames) / dt),
      redrawsPerS: Math.round((b.redraws - a.redraws) / dt),
      samplesPerS: Math.round((b.samples - a.samples) / dt),
    };
    log(`plots growing: ${a.livePoints} -> ${b.livePoints} points over ${dt.toFixed(2)} s: ${streaming.fps} frames/s, ${streaming.redrawsPerS} redraws/s, ${streaming.samplesPerS} samples/s`);
    await waitText('#session-state', /^(completed|failed)$/, CHARGE_MS);
    const late = await failedWhy();
    if (late === null) break;
    log(`attempt ${attempt}: the session failed in the service (${late}); the page shows it`);
    if (attempt >= ATTEMPTS) throw new Error(`${ATTEMPTS} sessions failed: ${late}`);
    await recover();
  }
  const done = await stats();
  log(`completed; ${done.samples} samples received, ${done.livePoints} in the plots`);
  if (done.livePoints < 100) throw new Error(`only ${done.livePoints} points plotted`);
  // The EVSE's polls came live too: the session card keeps the last one's numbers.
  const cpLive = await page.locator('#charging-cp').getAttribute('data-value', { timeout: STEP_MS });
  if (done.chargingPolls < 1 || !/^[A-F]$/.test(cpLive ?? '')) {
    throw new Error(`no EVSE poll of the session reached the live view (${done.chargingPolls} polls; CP ${JSON.stringify(cpLive)})`);
  }
  log(`live charging: ${done.chargingPolls} EVSE polls; the last: ${await text('#charging-cp')}, ${await text('#charging-energy')}, ${await text('#charging-soc')}`);
  await page.screenshot({ path: join(OUT, 'live-view.png'), fullPage: true });

  // ---- its session page ---------------------------------------------------------------
  await page.locator('#session-link').click();
  await waitText('#page-session-state', /^completed$/);
  // The charge ended on its 1 Wh target.
  await waitText('#charging-ended', /^target_reached$/);
  const chargedWh = await text('#charging-result-energy');
  await page.waitForFunction(() => window.__dashboardStats.replayPoints > 100, null, { timeout: STEP_MS });
  const rows = await page.locator('#state-history tbody tr').count();
  if (rows < 8) throw new Error(`the state history has ${rows} rows`);
  const [download] = await Promise.all([page.waitForEvent('download'), page.locator('#download-csv').click()]);
  const csvPath = join(OUT, `session-${sessionId}.csv`);
  await download.saveAs(csvPath);
  const csv = readFileSync(csvPath, 'utf8');
  const header = csv.split('\n')[0] ?? '';
  if (!header.startsWith('t_s,phase,fx_n,fy_n,fz_n,')) throw new Error(`CSV header: ${header}`);
  const lines = csv.trim().split('\n').length;
  log(`session page: charge ended target_reached, ${chargedWh} delivered; ${rows} state changes, ${(await stats()).replayPoints} samples replayed; CSV ${lines} lines: ${header}`);
  // From the top: a full-page shot draws the sticky header where the page is scrolled.
  await page.evaluate(() => window.scrollTo(0, 0));
  await page.screenshot({ path: join(OUT, 'session-page.png'), fullPage: true });

  // ---- the history lists it -----------------------------------------------------------
  await page.goto(`${URL}/#/sessions?state=completed`);
  await waitText('#sessions-table', new RegExp(sessionId.slice(0, 8)));
  log('history lists it under completed');

  // ---- a second charge, e-stopped -----------------------------------------------------
  await page.locator('nav a[href="#/"]').click();
  let stateAtStop;
  for (let attempt = 1; ; attempt++) {
    const before = (await stats()).samples;
    // A compact car (40 kWh) at 20 % with no target charges for hours: whenever the
    // e-stop lands, the session is still running, never completed.
    await startCharge({ car: 'compact', socPct: 20, targetWh: null });
    // Mid-insertion: plugging in, and samples of it on the plots.
    await waitText('#session-state', /^(plugging_in|failed)$/, CHARGE_MS);
    const why = await failedWhy();
    if (why !== null) {
      log(`attempt ${attempt}: the session failed in the service (${why})`);
      if (attempt >= ATTEMPTS) throw new Error(`${ATTEMPTS} sessions failed: ${why}`);
      await recover();
      continue;
    }
    await page.waitForFunction((n) => window.__dashboardStats.samples > n + 10, before, { timeout: STEP_MS, polling: 20 });
    stateAtStop = await text('#session-state');
    await page.locator('#estop').click();
    break;
  }
  await waitText('#session-state', /^aborted$/);
  await waitText('#notice', /Emergency stop sent/);
  log(`e-stop in ${stateAtStop}: aborted; ${await text('#notice')}`);
  await page.locator('#lock').waitFor({ state: 'visible', timeout: STEP_MS });
  await page.evaluate(() => window.scrollTo(0, 0));
  await page.screenshot({ path: join(OUT, 'estop-locked.png'), fullPage: true });
  await page.locator('#ack').click();
  await page.locator('#lock').waitFor({ state: 'detached', timeout: STEP_MS });
  await waitText('#notice', /unlocked/);
  log('acknowledged:', await text('#notice'));
  const res = await fetch(`${URL}/api/v1/stations/sim-1`, { headers: { authorization: `Bearer ${KEY}` } });
  const st = await res.json();
  if (st.status.locked_by !== null) throw new Error(`still locked: ${JSON.stringify(st.status)}`);

  // ---- parameters: calibrate from the paper's Table I ---------------------------------
  await page.locator('nav a[href="#/params"]').click();
  await page.locator('#paper-params').waitFor({ state: 'visible' });
  await page.locator('#cal-name').fill('paper table1 (e2e)');
  await page.locator('#cal-files').setInputFiles(join(process.cwd(), '../tests/data/table1_paper.csv'));
  await page.locator('#calibration-form button[type="submit"]').click();
  await page.locator('#calibration-table').waitFor({ state: 'visible' });
  // The first row is K of θx: derived from the paper's Table I it is the paper's own.
  const kx = await page.locator('#calibration-table tbody tr').first().locator('td.num').allTextContents();
  if (kx.length !== 2 || kx[0] !== kx[1]) throw new Error(`K_x derived vs paper: ${kx.join(' vs ')}`);
  await page.locator('#param-sets').getByText('paper table1 (e2e)').waitFor();
  log(`calibrated from Table I: K_x ${kx[0]} N/rad, as the paper's`);

  const summary = {
    session_id: sessionId,
    streaming_fps: streaming.fps,
    streaming_redraws_per_s: streaming.redrawsPerS,
    streaming_samples_per_s: streaming.samplesPerS,
    samples: (await stats()).samples,
    csv_lines: lines,
    e_stop_in: stateAtStop,
    problems,
  };
  writeFileSync(join(OUT, 'e2e-summary.json'), `${JSON.stringify(summary, null, 2)}\n`);
  log('summary', JSON.stringify(summary));
  if (problems.length) throw new Error(`the page reported problems:\n${problems.join('\n')}`);
  log('all good');
} catch (e) {
  if (page) await page.screenshot({ path: join(OUT, 'failure.png'), fullPage: true }).catch(() => {});
  console.error('FAILED:', e instanceof Error ? e.stack : e);
  if (problems.length) console.error(problems.join('\n'));
  process.exitCode = 1;
} finally {
  await context.close().catch(() => {});
  rmSync(profile, { recursive: true, force: true });
}
