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

use std::io::{BufRead as _, BufReader, Read as _, Write as _};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use serde_json::Value;
use sha2::{Digest as _, Sha256};

/// The service's start and each HTTP exchange.
const BOUND: Duration = Duration::from_secs(60);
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

struct Serve {
    child: Child,
    url: String,
    key: String,
}

impl Drop for Serve {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One service (or the unit tests' workers) at a time: the simulated station is paced
/// to the wall clock, and the machine may have only two cores.
static ONE_SERVICE: Mutex<()> = Mutex::new(());

fn serve(db: &Path) -> Serve {
    let mut child = Command::new(env!("CARGO_BIN_EXE_teslacharge"))
        .args(["serve", "--sim", "--listen", "127.0.0.1:0", "--db"])
        .arg(db)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("the binary starts");
    let stdout = child.stdout.take().expect("piped");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = BufReader::new(stdout).read_line(&mut line);
        let _ = tx.send(line);
    });
    let line = rx.recv_timeout(BOUND).expect("serve prints its JSON line");
    let ready: Value = serde_json::from_str(&line).unwrap_or_else(|e| panic!("{e}: {line:?}"));
    let url = ready["url"].as_str().expect("url").to_owned();
    let key = ready["operator_key"]
        .as_str()
        .expect("a new database's key")
        .to_owned();
    Serve { child, url, key }
}

/// A GET over HTTP/1.1: status, headers (lowercase names) and body.
fn get(url: &str, path: &str, extra: &str) -> (u16, Vec<(String, String)>, Vec<u8>) {
    let addr = url.strip_prefix("http://").expect("an http URL");
    let mut s = std::net::TcpStream::connect(addr).expect("connects");
    s.set_read_timeout(Some(BOUND)).expect("a timeout");
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\n{extra}Connection: close\r\n\r\n"
    )
    .expect("writes");
    let mut reply = Vec::new();
    s.read_to_end(&mut reply).expect("reads");
    let split = reply
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("an HTTP reply");
    let head = String::from_utf8_lossy(&reply[..split]).into_owned();
    let body = reply[split + 4..].to_vec();
    let mut lines = head.lines();
    let status = lines
        .next()
        .and_then(|l| l.split(' ').nth(1))
        .and_then(|c| c.parse().ok())
        .expect("a status line");
    let headers = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_owned()))
        .collect();
    (status, headers, body)
}

fn header<'a>(headers: &'a [(String, String)], name: &str) -> Option<&'a str> {
    headers
        .iter()
        .find(|(k, _)| k == name)
        .map(|(_, v)| v.as_str())
}

#[test]
fn the_service_serves_the_dashboard_with_its_content_types_and_cache_headers() {
    let _one = ONE_SERVICE
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let dir = tempfile::tempdir().expect("a temporary directory");
    let serve = serve(&dir.path().join("station.db"));

    let (status, headers, body) = get(&serve.url, "/", "");
    assert_eq!(status, 200);
    assert_eq!(
        header(&headers, "content-type"),
        Some("text/html; charset=utf-8")
    );
    assert_eq!(header(&headers, "cache-control"), Some("no-cache"));
    assert!(
        header(&headers, "content-security-policy")
            .is_some_and(|c| c.contains("default-src 'self'"))
    );
    let etag = header(&headers, "etag").expect("an ETag").to_owned();
    let page = String::from_utf8(body).expect("utf-8");
    assert!(page.contains("/assets/"), "{page}");
    // Revalidation of an unchanged page.
    let (status, _, body) = get(&serve.url, "/", &format!("If-None-Match: {etag}\r\n"));
    assert_eq!(status, 304);
    assert!(body.is_empty());

    let script = page
        .split("src=\"/assets/")
        .nth(1)
        .and_then(|s| s.split('"').next())
        .expect("the page names its script");
    let (status, headers, body) = get(&serve.url, &format!("/assets/{script}"), "");
    assert_eq!(status, 200);
    assert_eq!(
        header(&headers, "content-type"),
        Some("text/javascript; charset=utf-8")
    );
    assert_eq!(
        header(&headers, "cache-control"),
        Some("public, max-age=31536000, immutable")
    );
    assert!(body.len() > 10_000, "the bundle is there");
    let style = page
        .split("href=\"/assets/")
        .nth(1)
        .and_then(|s| s.split('"').next())
        .expect("the page names its styles");
    let (status, headers, _) = get(&serve.url, &format!("/assets/{style}"), "");
    assert_eq!(status, 200);
    assert_eq!(
        header(&headers, "content-type"),
        Some("text/css; charset=utf-8")
    );

    // Compressed when asked (the bundle is the largest thing a tablet downloads).
    let (_, headers, _) = get(
        &serve.url,
        &format!("/assets/{script}"),
        "Accept-Encoding: gzip\r\n",
    );
    assert_eq!(header(&headers, "content-encoding"), Some("gzip"));
    // An asset that is not in the build is an ordinary 404 problem.
    let (status, headers, _) = get(&serve.url, "/assets/nothing-here.js", "");
    assert_eq!(status, 404);
    assert_eq!(
        header(&headers, "content-type"),
        Some("application/problem+json")
    );
    let (status, _, _) = get(&serve.url, "/assets/../Cargo.toml", "");
    assert_eq!(status, 404);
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
    install_chromium_once();
    assert!(
        Path::new(CHROMIUM).exists(),
        "the dashboard's browser tests need Chromium at {CHROMIUM}. Install it: \
         `apt-get update && apt-get install -y --no-install-recommends chromium`"
    );
}

/// On a fresh Debian machine where the tests run as root (this project's machines and
/// CI), installs Debian's Chromium the first time it is missing, so the README's one
/// test command is enough, as it is for the Python and npm packages. Elsewhere it does
/// nothing and the assertion above says what to install.
fn install_chromium_once() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let root = Command::new("id")
            .arg("-u")
            .output()
            .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0");
        if Path::new(CHROMIUM).exists() || !root || !Path::new("/usr/bin/apt-get").exists() {
            return;
        }
        eprintln!("installing Debian's chromium for the browser tests (apt-get)");
        let ok = Command::new("sh")
            .args([
                "-c",
                "apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
                 --no-install-recommends chromium",
            ])
            .status()
            .is_ok_and(|s| s.success());
        if !ok {
            eprintln!("apt-get could not install chromium");
        }
    });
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
    // Not beside the browser test: on two cores, vitest's workers starve the simulated
    // station's wall-clock loops (its sensor stream goes stale).
    let _one = ONE_SERVICE
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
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
    let _one = ONE_SERVICE
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let dir = tempfile::tempdir().expect("a temporary directory");
    let serve = serve(&dir.path().join("station.db"));
    let artifacts = artifacts_dir();
    let mut cmd = Command::new("node");
    cmd.arg("e2e/dashboard.mjs")
        .current_dir(web_dir())
        .env("DASHBOARD_URL", &serve.url)
        .env("DASHBOARD_KEY", &serve.key)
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
