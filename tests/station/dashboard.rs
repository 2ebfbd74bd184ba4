//! The operator's dashboard (`web/`), end to end: the committed build matches its
//! sources, the binary serves it with the right headers, the web build's unit tests
//! pass (vitest), and a real headless Chromium (Debian's `chromium`, driven by
//! `playwright-core`) logs in to a real `teslacharge serve --sim`, runs a charge live to
//! `completed`, downloads its CSV from the session page, e-stops a second one to
//! `aborted` and acknowledges the locked station, and refuses a wrong key.
//!
//! Node and Chromium are required, not optional: without them these tests fail and
//! say how to install them (`.ci/run` does). `web/node_modules` is installed with
//! `npm ci` from the lockfile when it is missing. Screenshots and the browser's log
//! go to `target/dashboard-artifacts/`.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use sha2::{Digest as _, Sha256};

use crate::common::serve::{ServeProcess, get};
use crate::common::{one_station_blocking, whole_machine_blocking};

/// `npm ci` on a cold cache.
const NPM_CI_BOUND: Duration = Duration::from_secs(600);
/// The unit tests.
const VITEST_BOUND: Duration = Duration::from_secs(180);
/// The whole browser run (two charges of a few seconds each, plus Chromium's start);
/// each of its own waits is bounded too (`web/e2e/dashboard.mjs`).
const E2E_BOUND: Duration = Duration::from_secs(400);

/// The Chromium the browser tests drive (Debian's package).
const CHROMIUM: &str = "/usr/bin/chromium";

fn web_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("web")
}

fn artifacts_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/dashboard-artifacts");
    std::fs::create_dir_all(&dir).expect("target/dashboard-artifacts can be created");
    dir
}

// ---- the committed build -----------------------------------------------------------

/// The inputs of the web build: keep in step with `SOURCE_INPUTS` in
/// `web/scripts/source-hash.mjs`.
const SOURCE_INPUTS: &[&str] = &[
    "index.html",
    "package-lock.json",
    "tsconfig.json",
    "vite.config.ts",
    "scripts/source-hash.mjs",
    "src",
];

fn walk(root: &Path, rel: &Path, out: &mut Vec<String>) {
    let full = root.join(rel);
    if full.is_dir() {
        for entry in std::fs::read_dir(&full).expect("readable") {
            walk(root, &rel.join(entry.expect("readable").file_name()), out);
        }
    } else {
        let parts: Vec<String> = rel
            .components()
            .map(|c| c.as_os_str().to_string_lossy().into_owned())
            .collect();
        out.push(parts.join("/"));
    }
}

/// `web/scripts/source-hash.mjs`'s hash: sha256 over the sorted files, each as
/// `path \n length \n bytes \n`.
fn source_hash(root: &Path) -> String {
    let mut files = Vec::new();
    for input in SOURCE_INPUTS {
        walk(root, Path::new(input), &mut files);
    }
    // JavaScript's default sort compares UTF-16 code units; for these ASCII paths
    // that is byte order.
    files.sort();
    let mut hash = Sha256::new();
    for file in &files {
        let bytes = std::fs::read(root.join(file)).expect("readable");
        hash.update(format!("{file}\n{}\n", bytes.len()).as_bytes());
        hash.update(&bytes);
        hash.update(b"\n");
    }
    hex::encode(hash.finalize())
}

#[test]
fn the_committed_build_is_of_the_current_sources_and_is_the_one_embedded() {
    let web = web_dir();
    let recorded = std::fs::read_to_string(web.join("dist/source-hash.txt")).unwrap_or_else(|e| {
        panic!(
            "web/dist/source-hash.txt: {e}. Build the dashboard: cd web && npm ci && npm run build"
        )
    });
    let current = source_hash(&web);
    assert_eq!(
        recorded.trim(),
        current,
        "web/dist is stale: web/src (or the build's configuration) changed since it was \
         built. Rebuild and commit it: cd web && npm run build && git add dist"
    );
    assert_eq!(
        teslacharge::api::dashboard::source_hash(),
        Some(current.as_str()),
        "the binary embeds another build than web/dist (cargo reruns build.rs when web/dist changes)"
    );
    // Every asset index.html names is embedded.
    let index = std::str::from_utf8(
        teslacharge::api::dashboard::asset("index.html").expect("index.html is embedded"),
    )
    .expect("utf-8")
    .to_owned();
    let mut named = 0;
    for part in index.split("\"/assets/").skip(1) {
        let file = part.split('"').next().unwrap_or_default();
        assert!(
            teslacharge::api::dashboard::asset(&format!("assets/{file}")).is_some(),
            "{file} is named by index.html but not embedded"
        );
        named += 1;
    }
    assert!(
        named >= 2,
        "index.html names its script and its styles: {index}"
    );
    // (The inline icon's SVG names its XML namespace, an identifier, not a fetch.)
    for attr in ["src=\"http", "href=\"http", "src=\"//", "href=\"//"] {
        assert!(!index.contains(attr), "no external asset: {index}");
    }
}

// ---- the service ---------------------------------------------------------------------

/// `serve --sim` on a fresh database, with the operator key it printed.
fn serve(db: &Path) -> (ServeProcess, String) {
    let serve = ServeProcess::start(db, &[]);
    let key = serve
        .operator_key()
        .expect("a new database's key")
        .to_owned();
    (serve, key)
}

#[test]
fn the_service_serves_the_dashboard_with_its_content_types_and_cache_headers() {
    let _one = one_station_blocking();
    let dir = tempfile::tempdir().expect("a temporary directory");
    let (serve, _key) = serve(&dir.path().join("station.db"));
    let url = serve.url();

    let page = get(url, "/", "");
    assert_eq!(page.status, 200);
    assert_eq!(
        page.header("content-type"),
        Some("text/html; charset=utf-8")
    );
    assert_eq!(page.header("cache-control"), Some("no-cache"));
    assert!(
        page.header("content-security-policy")
            .is_some_and(|c| c.contains("default-src 'self'"))
    );
    let etag = page.header("etag").expect("an ETag").to_owned();
    let html = page.text();
    assert!(html.contains("/assets/"), "{html}");
    // Revalidation of an unchanged page.
    let again = get(url, "/", &format!("If-None-Match: {etag}\r\n"));
    assert_eq!(again.status, 304);
    assert!(again.body.is_empty());

    let script = html
        .split("src=\"/assets/")
        .nth(1)
        .and_then(|s| s.split('"').next())
        .expect("the page names its script");
    let bundle = get(url, &format!("/assets/{script}"), "");
    assert_eq!(bundle.status, 200);
    assert_eq!(
        bundle.header("content-type"),
        Some("text/javascript; charset=utf-8")
    );
    assert_eq!(
        bundle.header("cache-control"),
        Some("public, max-age=31536000, immutable")
    );
    assert!(bundle.body.len() > 10_000, "the bundle is there");
    let style = html
        .split("href=\"/assets/")
        .nth(1)
        .and_then(|s| s.split('"').next())
        .expect("the page names its styles");
    let styles = get(url, &format!("/assets/{style}"), "");
    assert_eq!(styles.status, 200);
    assert_eq!(
        styles.header("content-type"),
        Some("text/css; charset=utf-8")
    );

    // Compressed when asked (the bundle is the largest thing a tablet downloads).
    let gzipped = get(
        url,
        &format!("/assets/{script}"),
        "Accept-Encoding: gzip\r\n",
    );
    assert_eq!(gzipped.header("content-encoding"), Some("gzip"));
    // An asset that is not in the build is an ordinary 404 problem.
    let missing = get(url, "/assets/nothing-here.js", "");
    assert_eq!(missing.status, 404);
    assert_eq!(
        missing.header("content-type"),
        Some("application/problem+json")
    );
    assert_eq!(get(url, "/assets/../Cargo.toml", "").status, 404);
}

// ---- node, npm, chromium -------------------------------------------------------------

fn require_tools() {
    let node = Command::new("node").arg("--version").output();
    assert!(
        node.as_ref().is_ok_and(|o| o.status.success()),
        "the dashboard's tests need Node.js 20.19 or newer and npm (not found: {node:?}). \
         Install them, e.g. `apt-get install -y nodejs npm` or from nodejs.org, then run \
         `npm ci --prefix web`"
    );
    assert!(
        Path::new(CHROMIUM).exists(),
        "the dashboard's browser tests need Chromium at {CHROMIUM} (`.ci/run` installs it). \
         Install it once: `apt-get update && apt-get install -y --no-install-recommends chromium`"
    );
}

/// Waits for `child`, killing it after `bound`; its output went to `log`.
fn wait_bounded(mut child: Child, bound: Duration, what: &str, log: &Path) {
    let deadline = Instant::now() + bound;
    let status = loop {
        if let Some(status) = child.try_wait().expect("waitable") {
            break status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            let out = std::fs::read_to_string(log).unwrap_or_default();
            panic!(
                "{what} took longer than {bound:?}; its output ({}):\n{out}",
                log.display()
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let out = std::fs::read_to_string(log).unwrap_or_default();
    assert!(
        status.success(),
        "{what} failed ({status}); its output ({}):\n{out}",
        log.display()
    );
    println!("{out}");
}

fn run_logged(mut cmd: Command, bound: Duration, what: &str, log_name: &str) {
    let log = artifacts_dir().join(log_name);
    let file = std::fs::File::create(&log).expect("the log file");
    let child = cmd
        .stdin(Stdio::null())
        .stdout(file.try_clone().expect("a handle"))
        .stderr(file)
        .spawn()
        .unwrap_or_else(|e| panic!("{what} does not start: {e}"));
    wait_bounded(child, bound, what, &log);
}

/// `npm ci` once, when `web/node_modules` is missing.
fn node_modules() {
    static ONCE: Mutex<bool> = Mutex::new(false);
    let mut done = ONCE
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if *done {
        return;
    }
    require_tools();
    let web = web_dir();
    if !web.join("node_modules/playwright-core").exists()
        || !web.join("node_modules/vitest").exists()
    {
        let mut cmd = Command::new("npm");
        cmd.args(["ci", "--no-audit", "--no-fund"])
            .current_dir(&web);
        run_logged(cmd, NPM_CI_BOUND, "npm ci in web/", "npm-ci.log");
    }
    *done = true;
}

#[test]
fn the_web_builds_unit_tests_pass() {
    node_modules();
    // Beside no station: on two cores, vitest's workers starve a simulated station's
    // wall-clock loops (its sensor stream goes stale).
    let _all = whole_machine_blocking();
    let mut cmd = Command::new("npx");
    cmd.args(["--no-install", "vitest", "run"])
        .current_dir(web_dir());
    run_logged(
        cmd,
        VITEST_BOUND,
        "the web unit tests (vitest run)",
        "vitest.log",
    );
}

#[test]
fn a_charge_watched_stopped_and_acknowledged_in_headless_chromium() {
    node_modules();
    // Chromium beside a second station starved it: a stale FT stream failed the session.
    let _all = whole_machine_blocking();
    let dir = tempfile::tempdir().expect("a temporary directory");
    let (serve, key) = serve(&dir.path().join("station.db"));
    let artifacts = artifacts_dir();
    let mut cmd = Command::new("node");
    cmd.arg("e2e/dashboard.mjs")
        .current_dir(web_dir())
        .env("DASHBOARD_URL", serve.url())
        .env("DASHBOARD_KEY", &key)
        .env("DASHBOARD_ARTIFACTS", &artifacts)
        .env("DASHBOARD_PROFILE", dir.path().join("chromium-profile"))
        .env("CHROMIUM", CHROMIUM);
    run_logged(
        cmd,
        E2E_BOUND,
        "the browser test (web/e2e/dashboard.mjs)",
        "e2e.log",
    );
    for shot in ["live-view.png", "session-page.png", "estop-locked.png"] {
        let path = artifacts.join(shot);
        let len = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        assert!(
            len > 10_000,
            "{} is a screenshot ({len} bytes)",
            path.display()
        );
    }
    drop(serve);
}
