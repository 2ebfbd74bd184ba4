//! The station as an OCPP 1.6J charge point, judged by a central system that is not
//! ours: `tests/interop/ocpp_csms.py`, built on mobilityhouse's `ocpp` package, which
//! checks every message the station sends — and every answer it gives — against the
//! official OCPP 1.6 JSON schemas. Any message that fails them is a `call_error` or an
//! `InvalidResponse` event, and every test here asserts there were none.
//!
//! The CSMS prints one JSON event per line (`connected`, `call` with the payload and its
//! answer, `result` of a CALL the test asked it to send); the test drives it with one
//! JSON command per line on its stdin.

use std::path::Path;
use std::process::Stdio;
use std::time::Duration;

use serde_json::{Value, json};
use teslacharge::bay::{CarProfile, ParkedCar, Scenario};
use teslacharge::service::{Service, ServiceOptions};
use teslacharge::store::{SessionId, SessionState, Store};
use teslacharge::supervisor::network::{NetworkConfig, TrustedCa};
use teslacharge::supervisor::{StationConfig, StationId};
use tokio::io::{AsyncBufReadExt as _, AsyncWriteExt as _, BufReader};
use tokio::process::{Child, ChildStdin, Command};
use tokio::sync::mpsc;
use tokio::time::timeout;

/// Every wait is bounded by this.
const BOUND: Duration = Duration::from_secs(60);

/// The Python central system, running.
struct Csms {
    child: Child,
    stdin: ChildStdin,
    events: mpsc::UnboundedReceiver<Value>,
    /// Every event so far, in order.
    seen: Vec<Value>,
    /// Whether a wait has taken `seen[i]`.
    taken: Vec<bool>,
    /// Where the last wait that read new events began in `seen`.
    window: usize,
    port: u16,
    /// `ws` or `wss`.
    scheme: String,
}

impl Csms {
    async fn start(args: &[&str]) -> Self {
        let python = crate::common::python_with_requirements();
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/interop/ocpp_csms.py");
        let mut child = Command::new(python)
            .arg(script)
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .kill_on_drop(true)
            .spawn()
            .expect("the central system starts");
        let stdin = child.stdin.take().expect("stdin");
        let stdout = child.stdout.take().expect("stdout");
        let (tx, events) = mpsc::unbounded_channel();
        tokio::spawn(async move {
            let mut lines = BufReader::new(stdout).lines();
            while let Ok(Some(line)) = lines.next_line().await {
                let v: Value = serde_json::from_str(&line).unwrap_or_else(
                    |e| json!({"event": "unreadable", "line": line, "error": e.to_string()}),
                );
                if tx.send(v).is_err() {
                    break;
                }
            }
        });
        let mut csms = Self {
            child,
            stdin,
            events,
            seen: Vec::new(),
            taken: Vec::new(),
            window: 0,
            port: 0,
            scheme: String::new(),
        };
        let listening = csms
            .wait_for("listening", |e| e["event"] == "listening")
            .await;
        csms.port = u16::try_from(listening["port"].as_u64().expect("a port")).expect("a port");
        csms.scheme = listening["scheme"].as_str().unwrap_or("ws").to_owned();
        csms
    }

    fn url(&self) -> String {
        format!("{}://127.0.0.1:{}/ocpp", self.scheme, self.port)
    }

    /// The next event `wanted` accepts. The central system prints the answer to its own
    /// CALL and the station's next CALL from two tasks, so their order on its stdout is
    /// not always the order on the wire: an event the previous wait passed over while it
    /// looked for its own (and no wait took) counts too; older ones do not.
    async fn wait_for(&mut self, what: &str, wanted: impl Fn(&Value) -> bool) -> Value {
        let passed_over =
            (self.window..self.seen.len()).find(|&i| !self.taken[i] && wanted(&self.seen[i]));
        if let Some(i) = passed_over {
            self.taken[i] = true;
            return self.seen[i].clone();
        }
        self.window = self.seen.len();
        let found = timeout(BOUND, async {
            loop {
                let event = self.events.recv().await.expect("the central system runs");
                self.seen.push(event.clone());
                let take = wanted(&event);
                self.taken.push(take);
                if take {
                    return event;
                }
            }
        })
        .await;
        found.unwrap_or_else(|_| panic!("no {what} within {BOUND:?}; seen: {:#?}", self.seen))
    }

    /// The next CALL of `action` from the station.
    async fn call_from_station(&mut self, action: &str) -> Value {
        self.wait_for(action, |e| e["event"] == "call" && e["action"] == action)
            .await
    }

    /// The next StatusNotification of connector 1 with `status`.
    async fn status(&mut self, status: &str) -> Value {
        self.wait_for(&format!("status {status}"), |e| {
            e["event"] == "call"
                && e["action"] == "StatusNotification"
                && e["payload"]["connectorId"] == 1
                && e["payload"]["status"] == status
        })
        .await
    }

    async fn command(&mut self, command: Value) {
        let line = format!("{command}\n");
        self.stdin
            .write_all(line.as_bytes())
            .await
            .expect("the central system reads its commands");
    }

    /// Sends a CALL to the station; the station's answer (`payload` or `error`).
    async fn call(&mut self, action: &str, payload: Value) -> Value {
        self.command(json!({"call": action, "payload": payload}))
            .await;
        self.wait_for(&format!("the answer to {action}"), |e| {
            e["event"] == "result" && e["action"] == action
        })
        .await
    }

    /// Sets a configuration key of the station's; it must accept.
    async fn configure(&mut self, key: &str, value: &str) {
        let changed = self
            .call("ChangeConfiguration", json!({"key": key, "value": value}))
            .await;
        assert_eq!(changed["payload"]["status"], "Accepted", "{key}: {changed}");
    }

    /// Every CALL of `action` seen so far.
    fn calls(&self, action: &str) -> Vec<&Value> {
        self.seen
            .iter()
            .filter(|e| e["event"] == "call" && e["action"] == action)
            .collect()
    }

    /// No message of the station failed the schemas or the central system's reading.
    fn assert_no_protocol_errors(&self) {
        let bad: Vec<&Value> = self
            .seen
            .iter()
            .filter(|e| {
                e["event"] == "call_error"
                    || e["event"] == "unreadable"
                    || (e["event"] == "result" && e["error"]["code"] == "InvalidResponse")
            })
            .collect();
        assert!(bad.is_empty(), "protocol errors: {bad:#?}");
    }

    async fn quit(mut self) {
        let _ = self.stdin.write_all(b"{\"quit\": true}\n").await;
        let _ = timeout(Duration::from_secs(5), self.child.wait()).await;
    }
}

struct Station {
    service: Service,
    store: Store,
    dir: tempfile::TempDir,
}

fn network(url: &str) -> NetworkConfig {
    NetworkConfig::new(
        url,
        "sim-1",
        Some("s3cret-password".to_owned()),
        "TESLACHARGE",
    )
    .expect("a valid network")
}

async fn start_station(url: &str, dir: tempfile::TempDir) -> Station {
    start_station_with(network(url), dir).await
}

async fn start_station_with(network: NetworkConfig, dir: tempfile::TempDir) -> Station {
    let store = Store::open(dir.path().join("t.db")).await.unwrap();
    let mut station = StationConfig::simulated(StationId::parse("sim-1").unwrap());
    station.network = Some(network);
    let service = Service::start(store.clone(), vec![station], ServiceOptions::default())
        .await
        .unwrap();
    Station {
        service,
        store,
        dir,
    }
}

/// A central system with `args`, and the station connected to it and `Available`.
async fn online(args: &[&str]) -> (Csms, Station) {
    let mut csms = Csms::start(args).await;
    let station = start_station(&csms.url(), tempfile::tempdir().unwrap()).await;
    csms.status("Available").await;
    (csms, station)
}

/// The end of a test: no message failed the central system's checks; both stop.
async fn finish(csms: Csms, station: Station) {
    csms.assert_no_protocol_errors();
    finish_station(station).await;
    csms.quit().await;
}

async fn finish_station(station: Station) {
    station.service.shutdown().await;
}

impl Station {
    /// A session as the REST API would queue it, for `car`, with `id_tag`.
    async fn queue(&self, car: ParkedCar, id_tag: Option<&str>) -> SessionId {
        let scenario = Scenario::default();
        crate::common::queue_simulated_as(&self.service, &self.store, scenario, car, None, id_tag)
            .await
    }

    async fn wait_for(
        &self,
        id: &SessionId,
        wanted: impl Fn(SessionState) -> bool,
    ) -> SessionState {
        crate::common::wait_for_session(&self.store, id, wanted, BOUND).await
    }

    async fn energy_wh(&self, id: &SessionId) -> i64 {
        let row = self.store.get_session(id).await.unwrap().unwrap();
        row.result.expect("a result")["charging"]["energy_wh"]
            .as_i64()
            .expect("energy_wh")
    }
}

fn register(meter_values: &Value) -> i64 {
    meter_values["meterValue"][0]["sampledValue"]
        .as_array()
        .expect("sampled values")
        .iter()
        .find(|v| v["measurand"] == "Energy.Active.Import.Register")
        .and_then(|v| v["value"].as_str())
        .and_then(|v| v.parse().ok())
        .expect("an energy register")
}

/// The demonstration car at half charge: full within seconds.
fn demo_car() -> ParkedCar {
    ParkedCar {
        profile: CarProfile::DEMO,
        soc_pct: 50.0,
    }
}

/// A long charge: a compact car at 20 % with no target charges for minutes.
fn long_charge() -> ParkedCar {
    ParkedCar {
        profile: CarProfile::COMPACT,
        soc_pct: 20.0,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_central_system_boots_the_station_and_runs_a_remote_start_to_the_end() {
    let _one = crate::common::one_station().await;
    let mut csms = Csms::start(&["--heartbeat-interval", "1"]).await;
    let station = start_station(&csms.url(), tempfile::tempdir().unwrap()).await;

    // The link: basic auth as the charge point's id, the 1.6 subprotocol, the boot.
    let connected = csms
        .wait_for("a connection", |e| e["event"] == "connected")
        .await;
    assert_eq!(connected["cp_id"], "sim-1", "{connected}");
    assert_eq!(connected["auth"], "sim-1:s3cret-password", "{connected}");
    assert_eq!(connected["subprotocol"], "ocpp1.6", "{connected}");
    let boot = csms.call_from_station("BootNotification").await;
    assert_eq!(
        boot["payload"]["chargePointVendor"], "TeslaCharge",
        "{boot}"
    );
    assert_eq!(boot["payload"]["chargePointModel"], "TC-SIM", "{boot}");
    csms.status("Available").await;
    // Heartbeats at the accepted interval (1 s).
    let first = csms.call_from_station("Heartbeat").await;
    let second = csms.call_from_station("Heartbeat").await;
    let gap = second["t"].as_f64().unwrap() - first["t"].as_f64().unwrap();
    assert!((0.5..3.0).contains(&gap), "heartbeats {gap} s apart");

    // Meter values every second, then the remote start of the bay's car.
    csms.configure("MeterValueSampleInterval", "1").await;
    let started = csms
        .call(
            "RemoteStartTransaction",
            json!({"idTag": "TAG-1", "connectorId": 1}),
        )
        .await;
    assert_eq!(started["payload"]["status"], "Accepted", "{started}");
    csms.status("Preparing").await;
    let start = csms.call_from_station("StartTransaction").await;
    assert_eq!(start["payload"]["idTag"], "TAG-1", "{start}");
    assert_eq!(start["payload"]["connectorId"], 1, "{start}");
    let transaction_id = start["answer"]["transactionId"].as_i64().unwrap();
    let meter_start = start["payload"]["meterStart"].as_i64().unwrap();
    csms.status("Charging").await;
    let stop = csms.call_from_station("StopTransaction").await;
    csms.status("Finishing").await;
    csms.status("Available").await;

    // The session is the REST API's kind of session, with its id tag.
    let sessions = station
        .store
        .list_sessions(&teslacharge::store::SessionFilter {
            limit: 10,
            ..Default::default()
        })
        .await
        .unwrap();
    assert_eq!(sessions.len(), 1);
    let session = &sessions[0];
    assert_eq!(session.state, SessionState::Completed, "{session:?}");
    assert_eq!(session.id_tag.as_deref(), Some("TAG-1"));
    assert_eq!(session.vehicle_id, "ocpp:TAG-1");
    // No Authorize for a transaction the central system started itself.
    assert!(csms.calls("Authorize").is_empty());

    // MeterValues of the transaction, energy rising; the stop's meter equals the
    // session's energy, and the car full is a local stop.
    let meters: Vec<i64> = csms
        .calls("MeterValues")
        .iter()
        .filter(|m| m["payload"]["transactionId"] == transaction_id)
        .map(|m| register(&m["payload"]))
        .collect();
    assert!(meters.len() >= 2, "MeterValues: {meters:?}");
    assert!(meters.windows(2).all(|w| w[0] <= w[1]), "{meters:?}");
    assert!(meters.last() > meters.first(), "{meters:?}");
    assert_eq!(stop["payload"]["transactionId"], transaction_id, "{stop}");
    assert_eq!(stop["payload"]["reason"], "Local", "{stop}");
    let meter_stop = stop["payload"]["meterStop"].as_i64().unwrap();
    assert_eq!(
        meter_stop - meter_start,
        station.energy_wh(&session.id).await,
        "{stop}"
    );
    assert!(meter_stop > meter_start, "{stop}");
    let data = stop["payload"]["transactionData"].as_array().unwrap();
    assert_eq!(data.len(), 2, "{stop}");
    finish(csms, station).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rest_session_is_authorized_and_a_remote_stop_ends_its_charge() {
    let _one = crate::common::one_station().await;
    let (mut csms, station) = online(&["--reject-tag", "BAD-TAG"]).await;

    let id = station.queue(long_charge(), Some("APP-USER-42")).await;
    csms.status("Preparing").await;
    let authorize = csms.call_from_station("Authorize").await;
    assert_eq!(authorize["payload"]["idTag"], "APP-USER-42", "{authorize}");
    let start = csms.call_from_station("StartTransaction").await;
    assert_eq!(start["payload"]["idTag"], "APP-USER-42", "{start}");
    let transaction_id = start["answer"]["transactionId"].as_i64().unwrap();
    csms.status("Charging").await;

    let stopped = csms
        .call(
            "RemoteStopTransaction",
            json!({"transactionId": transaction_id}),
        )
        .await;
    assert_eq!(stopped["payload"]["status"], "Accepted", "{stopped}");
    let stop = csms.call_from_station("StopTransaction").await;
    assert_eq!(stop["payload"]["reason"], "Remote", "{stop}");
    assert_eq!(stop["payload"]["transactionId"], transaction_id, "{stop}");
    csms.status("Finishing").await;
    csms.status("Available").await;
    assert_eq!(
        station.wait_for(&id, SessionState::is_terminal).await,
        SessionState::Aborted
    );
    let meter_start = start["payload"]["meterStart"].as_i64().unwrap();
    let meter_stop = stop["payload"]["meterStop"].as_i64().unwrap();
    assert_eq!(meter_stop - meter_start, station.energy_wh(&id).await);
    // A transaction that is not there cannot be stopped.
    let unknown = csms
        .call(
            "RemoteStopTransaction",
            json!({"transactionId": transaction_id + 100}),
        )
        .await;
    assert_eq!(unknown["payload"]["status"], "Rejected", "{unknown}");

    // A tag the central system refuses: no energy, no transaction, the plug comes out.
    let refused = station.queue(demo_car(), Some("BAD-TAG")).await;
    let authorize = csms
        .wait_for("the refused tag's Authorize", |e| {
            e["event"] == "call" && e["action"] == "Authorize" && e["payload"]["idTag"] == "BAD-TAG"
        })
        .await;
    assert_eq!(authorize["answer"]["idTagInfo"]["status"], "Invalid");
    assert_eq!(
        station.wait_for(&refused, SessionState::is_terminal).await,
        SessionState::Failed
    );
    let row = station.store.get_session(&refused).await.unwrap().unwrap();
    assert_eq!(
        row.failure_reason.as_deref(),
        Some("not_authorized"),
        "{row:?}"
    );
    csms.status("Available").await;
    assert_eq!(
        csms.calls("StartTransaction").len(),
        1,
        "no transaction for it"
    );
    assert!(
        station
            .store
            .charging_samples(&refused)
            .await
            .unwrap()
            .iter()
            .all(|s| !s.pwm),
        "nothing offered"
    );
    finish(csms, station).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rejected_boot_is_retried_and_the_central_systems_requests_are_answered() {
    let _one = crate::common::one_station().await;
    let mut csms = Csms::start(&["--boot-status", "Rejected", "--boot-interval", "1"]).await;
    let station = start_station(&csms.url(), tempfile::tempdir().unwrap()).await;

    // Rejected: nothing but boots, one interval apart; then accepted.
    let first = csms.call_from_station("BootNotification").await;
    assert_eq!(first["answer"]["status"], "Rejected");
    let second = csms.call_from_station("BootNotification").await;
    let gap = second["t"].as_f64().unwrap() - first["t"].as_f64().unwrap();
    assert!(gap >= 0.9, "booted again after {gap} s, not the interval");
    csms.command(json!({"boot_status": "Accepted"})).await;
    let accepted = csms
        .wait_for("an accepted boot", |e| {
            e["event"] == "call"
                && e["action"] == "BootNotification"
                && e["answer"]["status"] == "Accepted"
        })
        .await;
    let before: Vec<&Value> = csms
        .seen
        .iter()
        .filter(|e| e["event"] == "call" && e["t"].as_f64() < accepted["t"].as_f64())
        .filter(|e| e["action"] != "BootNotification")
        .collect();
    assert!(before.is_empty(), "sent while rejected: {before:#?}");
    csms.status("Available").await;

    // The configuration: every key, and unknown ones named.
    let all = csms.call("GetConfiguration", json!({})).await;
    let keys: Vec<&str> = all["payload"]["configurationKey"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|k| k["key"].as_str())
        .collect();
    for key in [
        "HeartbeatInterval",
        "MeterValueSampleInterval",
        "ConnectionTimeOut",
        "NumberOfConnectors",
    ] {
        assert!(keys.contains(&key), "{key} in {keys:?}");
    }
    let some = csms
        .call(
            "GetConfiguration",
            json!({"key": ["HeartbeatInterval", "NoSuchKey"]}),
        )
        .await;
    assert_eq!(
        some["payload"]["unknownKey"],
        json!(["NoSuchKey"]),
        "{some}"
    );
    let unknown = csms
        .call(
            "ChangeConfiguration",
            json!({"key": "NoSuchKey", "value": "1"}),
        )
        .await;
    assert_eq!(unknown["payload"]["status"], "NotSupported", "{unknown}");
    let read_only = csms
        .call(
            "ChangeConfiguration",
            json!({"key": "NumberOfConnectors", "value": "2"}),
        )
        .await;
    assert_eq!(read_only["payload"]["status"], "Rejected", "{read_only}");

    // Messages the station does not support, and one 1.6 does not have.
    let reserve = csms
        .call(
            "ReserveNow",
            json!({"connectorId": 1, "expiryDate": "2030-01-01T00:00:00Z", "idTag": "X", "reservationId": 1}),
        )
        .await;
    assert_eq!(reserve["error"]["code"], "NotSupported", "{reserve}");
    let moon = csms.call("FlyToTheMoon", json!({})).await;
    assert_eq!(moon["error"]["code"], "NotImplemented", "{moon}");
    let data = csms.call("DataTransfer", json!({"vendorId": "acme"})).await;
    assert_eq!(data["payload"]["status"], "UnknownVendorId", "{data}");

    // TriggerMessage.
    let trigger = csms
        .call(
            "TriggerMessage",
            json!({"requestedMessage": "StatusNotification", "connectorId": 1}),
        )
        .await;
    assert_eq!(trigger["payload"]["status"], "Accepted", "{trigger}");
    csms.status("Available").await;
    let diagnostics = csms
        .call(
            "TriggerMessage",
            json!({"requestedMessage": "DiagnosticsStatusNotification"}),
        )
        .await;
    assert_eq!(
        diagnostics["payload"]["status"], "NotImplemented",
        "{diagnostics}"
    );

    // Availability: out of service refuses new sessions; back in, it takes them.
    let out = csms
        .call(
            "ChangeAvailability",
            json!({"connectorId": 0, "type": "Inoperative"}),
        )
        .await;
    assert_eq!(out["payload"]["status"], "Accepted", "{out}");
    csms.status("Unavailable").await;
    let handle = station.service.supervisor().station("sim-1").unwrap();
    assert!(matches!(
        handle.reserve(),
        Err(teslacharge::supervisor::SupervisorError::OutOfService(_))
    ));
    let start = csms
        .call("RemoteStartTransaction", json!({"idTag": "TAG-2"}))
        .await;
    assert_eq!(start["payload"]["status"], "Rejected", "{start}");
    let back = csms
        .call(
            "ChangeAvailability",
            json!({"connectorId": 0, "type": "Operative"}),
        )
        .await;
    assert_eq!(back["payload"]["status"], "Accepted", "{back}");
    csms.status("Available").await;
    assert!(handle.reserve().is_ok());

    // Unlock with nothing plugged in; a reset reconnects and boots again.
    let unlock = csms
        .call("UnlockConnector", json!({"connectorId": 1}))
        .await;
    assert_eq!(unlock["payload"]["status"], "Unlocked", "{unlock}");
    let boots = csms.calls("BootNotification").len();
    let reset = csms.call("Reset", json!({"type": "Soft"})).await;
    assert_eq!(reset["payload"]["status"], "Accepted", "{reset}");
    csms.wait_for("a reconnection", |e| e["event"] == "connected")
        .await;
    csms.call_from_station("BootNotification").await;
    assert_eq!(csms.calls("BootNotification").len(), boots + 1);
    finish(csms, station).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_charged_while_the_central_system_was_down_reaches_it_after_a_restart() {
    let _one = crate::common::one_station().await;
    // A port with nothing listening: the station charges offline.
    let port = {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        listener.local_addr().unwrap().port()
    };
    let url = format!("ws://127.0.0.1:{port}/ocpp");
    let dir = tempfile::tempdir().unwrap();
    let station = start_station(&url, dir).await;
    let id = station.queue(demo_car(), Some("OFFLINE-1")).await;
    assert_eq!(
        station.wait_for(&id, SessionState::is_terminal).await,
        SessionState::Completed
    );
    let energy = station.energy_wh(&id).await;
    assert!(energy > 0);
    // The service restarts on the same file before the central system is back.
    let Station { service, dir, .. } = station;
    service.shutdown().await;
    let station = start_station(&url, dir).await;

    let mut csms = Csms::start(&["--port", &port.to_string()]).await;
    let stop = csms.call_from_station("StopTransaction").await;
    let starts = csms.calls("StartTransaction");
    assert_eq!(starts.len(), 1, "one StartTransaction: {starts:#?}");
    let start = starts[0].clone();
    assert_eq!(start["payload"]["idTag"], "OFFLINE-1");
    let transaction_id = start["answer"]["transactionId"].as_i64().unwrap();
    assert_eq!(stop["payload"]["transactionId"], transaction_id, "{stop}");
    // In order: the start, its meter values, the stop — each once.
    let order: Vec<&str> = csms
        .seen
        .iter()
        .filter(|e| e["event"] == "call")
        .filter_map(|e| e["action"].as_str())
        .filter(|a| ["StartTransaction", "MeterValues", "StopTransaction"].contains(a))
        .collect();
    assert_eq!(order.first(), Some(&"StartTransaction"), "{order:?}");
    assert_eq!(order.last(), Some(&"StopTransaction"), "{order:?}");
    assert_eq!(order.iter().filter(|a| **a == "StopTransaction").count(), 1);
    let meter_start = start["payload"]["meterStart"].as_i64().unwrap();
    let meter_stop = stop["payload"]["meterStop"].as_i64().unwrap();
    assert_eq!(meter_stop - meter_start, energy, "{stop}");
    assert_eq!(stop["payload"]["reason"], "Local", "{stop}");
    // Nothing left to send.
    csms.status("Available").await;
    assert!(station.store.ocpp_outbox("sim-1").await.unwrap().is_empty());
    finish(csms, station).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_emergency_stop_while_charging_stops_the_transaction_and_the_station_is_unavailable() {
    let _one = crate::common::one_station().await;
    let (mut csms, station) = online(&[]).await;
    let id = station.queue(long_charge(), None).await;
    let authorize = csms.call_from_station("Authorize").await;
    assert_eq!(
        authorize["payload"]["idTag"], "TESLACHARGE",
        "the default tag: {authorize}"
    );
    csms.call_from_station("StartTransaction").await;
    csms.status("Charging").await;

    let handle = station.service.supervisor().station("sim-1").unwrap();
    let outcome = handle.estop().await.unwrap();
    assert_eq!(outcome.aborted_session, Some(id));
    let stop = csms.call_from_station("StopTransaction").await;
    assert_eq!(stop["payload"]["reason"], "EmergencyStop", "{stop}");
    // Locked: the plug may be in the car.
    let unavailable = csms.status("Unavailable").await;
    assert!(
        unavailable["payload"]["info"]
            .as_str()
            .unwrap_or_default()
            .contains("operator"),
        "{unavailable}"
    );
    let unlock = csms
        .call("UnlockConnector", json!({"connectorId": 1}))
        .await;
    assert_eq!(unlock["payload"]["status"], "UnlockFailed", "{unlock}");
    finish(csms, station).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restart_mid_charge_stops_the_transaction_with_reboot_and_sends_it_after() {
    let _one = crate::common::one_station().await;
    let (mut csms, station) = online(&[]).await;
    csms.configure("MeterValueSampleInterval", "1").await;
    station.queue(long_charge(), Some("TAG-R")).await;
    let start = csms.call_from_station("StartTransaction").await;
    let transaction_id = start["answer"]["transactionId"].as_i64().unwrap();
    csms.call_from_station("MeterValues").await;
    let metered = csms.call_from_station("MeterValues").await;
    let last_register = register(&metered["payload"]);

    let Station { service, dir, .. } = station;
    service.shutdown().await;
    csms.wait_for("the link closed", |e| e["event"] == "disconnected")
        .await;
    let station = start_station(&csms.url(), dir).await;
    let stop = csms.call_from_station("StopTransaction").await;
    assert_eq!(stop["payload"]["transactionId"], transaction_id, "{stop}");
    assert_eq!(stop["payload"]["reason"], "Reboot", "{stop}");
    assert!(
        stop["payload"]["meterStop"].as_i64().unwrap() >= last_register,
        "{stop} after {last_register} Wh"
    );
    // The session was interrupted: the station is locked until an operator looks.
    let unavailable = csms.status("Unavailable").await;
    assert!(
        unavailable["payload"]["info"]
            .as_str()
            .unwrap_or_default()
            .contains("operator"),
        "{unavailable}"
    );
    assert_eq!(csms.calls("StopTransaction").len(), 1);
    finish(csms, station).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serve_sim_ocpp_url_runs_a_remote_start_from_the_central_system() {
    // Without --sim there is no station to connect: refused before anything starts.
    let refused = std::process::Command::new(env!("CARGO_BIN_EXE_teslacharge"))
        .args(["serve", "--ocpp-url", "ws://127.0.0.1:9/ocpp"])
        .output()
        .unwrap();
    assert_eq!(refused.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("--sim"),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );

    let _one = crate::common::one_station().await;
    let mut csms = Csms::start(&[]).await;
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("serve.db");
    let url = csms.url();
    let serve = tokio::task::spawn_blocking(move || {
        crate::common::serve::ServeProcess::start(&db, &["--ocpp-url", &url])
    })
    .await
    .unwrap();
    assert_eq!(
        serve.ready["ocpp"]["sim-1"],
        format!("{}/sim-1", csms.url()),
        "{}",
        serve.ready
    );
    let connected = csms
        .wait_for("a connection", |e| e["event"] == "connected")
        .await;
    assert_eq!(connected["path"], "/ocpp/sim-1", "{connected}");
    csms.status("Available").await;
    let started = csms
        .call("RemoteStartTransaction", json!({"idTag": "CLI-TAG"}))
        .await;
    assert_eq!(started["payload"]["status"], "Accepted", "{started}");
    let start = csms.call_from_station("StartTransaction").await;
    assert_eq!(start["payload"]["idTag"], "CLI-TAG", "{start}");
    let stop = csms.call_from_station("StopTransaction").await;
    assert_eq!(
        stop["payload"]["transactionId"], start["answer"]["transactionId"],
        "{stop}"
    );
    csms.status("Available").await;
    csms.assert_no_protocol_errors();
    drop(serve);
    csms.quit().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wss_central_system_is_reached_over_tls_trusting_its_ca_and_no_other() {
    let _one = crate::common::one_station().await;
    let tls = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/ocpp-tls");
    let (cert, key) = (tls.join("server.pem"), tls.join("server.key"));
    let mut csms = Csms::start(&[
        "--tls-cert",
        cert.to_str().unwrap(),
        "--tls-key",
        key.to_str().unwrap(),
    ])
    .await;
    assert!(csms.url().starts_with("wss://127.0.0.1:"), "{}", csms.url());

    // Trusting the test CA: the link is up, basic auth inside TLS (security profile 2).
    let ca = std::fs::read(tls.join("ca.pem")).unwrap();
    let mut trusting = network(&csms.url());
    trusting.trusted_ca = Some(TrustedCa {
        path: tls.join("ca.pem"),
        pem: ca.into(),
    });
    let station = start_station_with(trusting, tempfile::tempdir().unwrap()).await;
    let connected = csms
        .wait_for("a connection", |e| e["event"] == "connected")
        .await;
    assert_eq!(connected["auth"], "sim-1:s3cret-password", "{connected}");
    csms.call_from_station("BootNotification").await;
    csms.status("Available").await;
    finish_station(station).await;
    csms.wait_for("the link closed", |e| e["event"] == "disconnected")
        .await;

    // Trusting only the public roots, the same central system's certificate is refused:
    // no connection, whatever the station retries.
    let station = start_station_with(network(&csms.url()), tempfile::tempdir().unwrap()).await;
    tokio::time::sleep(Duration::from_secs(3)).await;
    let connections = csms
        .seen
        .iter()
        .filter(|e| e["event"] == "connected")
        .count();
    while let Ok(event) = csms.events.try_recv() {
        assert_ne!(
            event["event"], "connected",
            "connected without trusting the CA: {event}"
        );
        csms.seen.push(event);
        csms.taken.push(false);
    }
    assert_eq!(connections, 1);
    csms.assert_no_protocol_errors();
    finish_station(station).await;
    csms.quit().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_link_lost_mid_charge_reconnects_boots_again_and_the_transaction_goes_on() {
    let _one = crate::common::one_station().await;
    let (mut csms, station) = online(&[]).await;
    csms.configure("MeterValueSampleInterval", "1").await;
    let id = station.queue(long_charge(), Some("TAG-L")).await;
    let start = csms.call_from_station("StartTransaction").await;
    let transaction_id = start["answer"]["transactionId"].as_i64().unwrap();
    csms.call_from_station("MeterValues").await;

    // The central system drops the link: the station is back within seconds, boots
    // again, and its transaction goes on under the same id.
    csms.command(json!({"close": true})).await;
    csms.wait_for("the link closed", |e| e["event"] == "disconnected")
        .await;
    csms.wait_for("a reconnection", |e| e["event"] == "connected")
        .await;
    csms.call_from_station("BootNotification").await;
    let metered = csms.call_from_station("MeterValues").await;
    assert_eq!(
        metered["payload"]["transactionId"], transaction_id,
        "{metered}"
    );
    let stopped = csms
        .call(
            "RemoteStopTransaction",
            json!({"transactionId": transaction_id}),
        )
        .await;
    assert_eq!(stopped["payload"]["status"], "Accepted", "{stopped}");
    let stop = csms.call_from_station("StopTransaction").await;
    assert_eq!(stop["payload"]["transactionId"], transaction_id, "{stop}");
    assert_eq!(
        station.wait_for(&id, SessionState::is_terminal).await,
        SessionState::Aborted
    );
    assert_eq!(csms.calls("StartTransaction").len(), 1);
    let meter_start = start["payload"]["meterStart"].as_i64().unwrap();
    let meter_stop = stop["payload"]["meterStop"].as_i64().unwrap();
    assert_eq!(meter_stop - meter_start, station.energy_wh(&id).await);
    finish(csms, station).await;
}
