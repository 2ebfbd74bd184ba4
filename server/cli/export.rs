//! `teslacharge export SESSION --format csv|json [--db PATH] [--out FILE]`: a session's
//! telemetry, in the same shapes as `GET /api/v1/sessions/{id}/telemetry`.
//!
//! Writes to standard output unless `--out`. Exit codes: 0 done; 2 bad input (a
//! malformed or unknown session id, no database at `--db`); 1 the database or the
//! output failed.

use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use teslacharge::store::telemetry::{telemetry_csv, telemetry_json};
use teslacharge::store::{SessionId, Store};

use super::keys::DEFAULT_DB;

/// `export` arguments.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// The session's id (32 hex digits, as the API shows it).
    session: String,
    /// csv (the header of the API's CSV) or json (`{"session_id", "samples": [...]}`).
    #[arg(long, value_enum)]
    format: FormatArg,
    /// The station's SQLite database.
    #[arg(long, value_name = "PATH", default_value = DEFAULT_DB)]
    db: PathBuf,
    /// Write here instead of standard output.
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
}

/// `--format`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum FormatArg {
    /// CSV, one row per control cycle.
    Csv,
    /// JSON, SI throughout.
    Json,
}

enum Failure {
    Input(String),
    Runtime(String),
}

/// Runs `export`.
pub fn run(args: &ExportArgs) -> ExitCode {
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(runtime) => runtime,
        Err(e) => {
            let _ = writeln!(
                std::io::stderr(),
                "error: cannot start the async runtime: {e}"
            );
            return ExitCode::from(1);
        }
    };
    let (code, message) = match runtime.block_on(execute(args)) {
        Ok(()) => return ExitCode::SUCCESS,
        Err(Failure::Input(m)) => (2, m),
        Err(Failure::Runtime(m)) => (1, m),
    };
    let _ = writeln!(std::io::stderr(), "error: {message}");
    ExitCode::from(code)
}

async fn execute(args: &ExportArgs) -> Result<(), Failure> {
    let id = SessionId::parse(&args.session).map_err(|_| {
        Failure::Input(format!(
            "{:?} is not a session id (expected 32 lowercase hex digits)",
            args.session
        ))
    })?;
    if !args.db.exists() {
        return Err(Failure::Input(format!(
            "no database at {} (give --db PATH)",
            args.db.display()
        )));
    }
    let runtime_err = |e: teslacharge::store::StoreError| Failure::Runtime(e.to_string());
    let store = Store::open(&args.db).await.map_err(runtime_err)?;
    let result = async {
        if store.get_session(&id).await.map_err(runtime_err)?.is_none() {
            return Err(Failure::Input(format!(
                "no session {id} in {}",
                args.db.display()
            )));
        }
        let rows = store.telemetry(&id).await.map_err(runtime_err)?;
        Ok(match args.format {
            FormatArg::Csv => telemetry_csv(&rows),
            FormatArg::Json => {
                let mut text = serde_json::to_string(&telemetry_json(id, &rows))
                    .map_err(|e| Failure::Runtime(format!("cannot format JSON: {e}")))?;
                text.push('\n');
                text
            }
        })
    }
    .await;
    store.close().await;
    let text = result?;
    match &args.out {
        Some(path) => std::fs::write(path, text)
            .map_err(|e| Failure::Runtime(format!("cannot write {}: {e}", path.display()))),
        None => {
            let mut stdout = std::io::stdout().lock();
            match stdout
                .write_all(text.as_bytes())
                .and_then(|()| stdout.flush())
            {
                // A reader that stopped early (`| head`) is not a failure of ours.
                Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(Failure::Runtime(
                    format!("cannot write to standard output: {e}"),
                )),
                _ => Ok(()),
            }
        }
    }
}
