//! `teslacharge serve --sim` as a process, as a newcomer or a script starts it: on
//! `127.0.0.1:0` and a database of the test's, its first standard-output line read as the
//! JSON that says where it listens; and a minimal HTTP/1.1 GET to talk to it. The process
//! is killed when the value is dropped.
//!
//! A test that starts one holds [`super::one_station_blocking`]: the process runs a
//! simulated station in real time.

use std::io::{BufRead as _, BufReader, Read as _, Write as _};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use serde_json::Value;

/// The service's start and each HTTP exchange.
pub const BOUND: Duration = Duration::from_secs(60);

/// A running `teslacharge serve --sim`.
pub struct ServeProcess {
    pub child: Child,
    /// The JSON line it printed when ready.
    pub ready: Value,
}

impl Drop for ServeProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl ServeProcess {
    /// Starts `serve --sim --listen 127.0.0.1:0 --db DB EXTRA…` and waits (bounded) for
    /// its JSON line.
    pub fn start(db: &Path, extra: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_teslacharge"))
            .args(["serve", "--sim", "--listen", "127.0.0.1:0", "--db"])
            .arg(db)
            .args(extra)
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
        Self { child, ready }
    }

    /// The base URL it printed (`http://127.0.0.1:PORT`).
    pub fn url(&self) -> &str {
        self.ready["url"]
            .as_str()
            .expect("the ready line has a url")
    }

    /// The operator key it printed: only on a database that had none.
    pub fn operator_key(&self) -> Option<&str> {
        self.ready.get("operator_key").and_then(Value::as_str)
    }
}

/// An HTTP reply: status, headers (lowercase names) and body.
pub struct HttpReply {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl HttpReply {
    /// The first header of that (lowercase) name.
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }

    /// The body as text.
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
}

/// The header line that authorises a request with `key`.
pub fn bearer(key: &str) -> String {
    format!("Authorization: Bearer {key}\r\n")
}

/// A GET over HTTP/1.1 on loopback, with `extra` header lines (each ending in `\r\n`).
pub fn get(url: &str, path: &str, extra: &str) -> HttpReply {
    request(url, "GET", path, extra, None)
}

/// A POST of a JSON body over HTTP/1.1 on loopback, with `extra` header lines.
pub fn post_json(url: &str, path: &str, extra: &str, body: &Value) -> HttpReply {
    request(url, "POST", path, extra, Some(body))
}

fn request(url: &str, method: &str, path: &str, extra: &str, body: Option<&Value>) -> HttpReply {
    let addr = url.strip_prefix("http://").expect("an http URL");
    let mut s = std::net::TcpStream::connect(addr).expect("connects");
    s.set_read_timeout(Some(BOUND)).expect("a timeout");
    let body = body.map(Value::to_string).unwrap_or_default();
    let content = if body.is_empty() {
        String::new()
    } else {
        format!(
            "Content-Type: application/json\r\nContent-Length: {}\r\n",
            body.len()
        )
    };
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\n{extra}{content}Connection: close\r\n\r\n{body}"
    )
    .expect("writes");
    let mut reply = Vec::new();
    s.read_to_end(&mut reply).expect("reads");
    let split = reply
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .unwrap_or_else(|| panic!("not HTTP: {:?}", String::from_utf8_lossy(&reply)));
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
    HttpReply {
        status,
        headers,
        body,
    }
}
