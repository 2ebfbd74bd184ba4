//! `teslacharge keys …`: create, list and revoke API keys in the station's database.
//!
//! The database is `--db PATH`, by default `teslacharge.db` in the working directory
//! (the same default as `serve --db`). `create` makes the file if it does not exist;
//! `list` and `revoke` refuse a missing file rather than create an empty one.
//! `create` prints the key alone on standard output (one line, so `KEY=$(teslacharge
//! keys create …)` works); it is shown this once and only its hash is stored.
//! Exit codes: 0 done, 2 bad input (a blank name, an unknown key id, no database), 1 the
//! database failed.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use teslacharge::store::{KeyId, KeyName, Role, Store, StoreError};

/// The database file when `--db` is not given.
pub const DEFAULT_DB: &str = "teslacharge.db";

/// `teslacharge keys` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum KeysCommand {
    /// Create a key and print it (alone, once) on standard output.
    Create {
        /// What the key may do: operator (everything) or app (its own sessions).
        #[arg(long, value_enum)]
        role: RoleArg,
        /// A name for people (1 to 100 characters).
        #[arg(long)]
        name: String,
        #[command(flatten)]
        db: DbArg,
    },
    /// List the keys (never the keys themselves).
    List {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        db: DbArg,
    },
    /// Revoke a key at once.
    Revoke {
        /// The key's id (from `keys list`).
        id: i64,
        #[command(flatten)]
        db: DbArg,
    },
}

/// `--db`.
#[derive(Debug, clap::Args)]
pub struct DbArg {
    /// The station's SQLite database.
    #[arg(long, value_name = "PATH", default_value = DEFAULT_DB)]
    db: PathBuf,
}

/// `--role`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum RoleArg {
    /// Everything.
    Operator,
    /// Create, read and stop its own sessions; read stations.
    App,
}

impl From<RoleArg> for Role {
    fn from(role: RoleArg) -> Self {
        match role {
            RoleArg::Operator => Self::Operator,
            RoleArg::App => Self::App,
        }
    }
}

/// Why a command failed, and so its exit code.
enum Failure {
    /// Bad input: exit 2.
    Input(String),
    /// The database or the output failed: exit 1.
    Runtime(String),
}

impl From<StoreError> for Failure {
    fn from(e: StoreError) -> Self {
        match e {
            StoreError::Invalid { .. } | StoreError::KeyNotFound(_) => Self::Input(e.to_string()),
            other => Self::Runtime(other.to_string()),
        }
    }
}

/// Runs a `keys` subcommand.
pub fn run(command: KeysCommand) -> ExitCode {
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(runtime) => runtime,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return ExitCode::from(1);
        }
    };
    match runtime.block_on(execute(command)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Input(message)) => {
            eprintln!("error: {message}");
            ExitCode::from(2)
        }
        Err(Failure::Runtime(message)) => {
            eprintln!("error: {message}");
            ExitCode::from(1)
        }
    }
}

async fn open_existing(path: &Path) -> Result<Store, Failure> {
    if !path.exists() {
        return Err(Failure::Input(format!(
            "no database at {} (give --db PATH)",
            path.display()
        )));
    }
    Ok(Store::open(path).await?)
}

async fn execute(command: KeysCommand) -> Result<(), Failure> {
    let mut out = std::io::stdout().lock();
    let write_failed = |e: std::io::Error| Failure::Runtime(format!("writing the output: {e}"));
    match command {
        KeysCommand::Create { role, name, db } => {
            let name = KeyName::parse(&name)?;
            let store = Store::open(&db.db).await?;
            let created = store.create_key(&name, role.into()).await?;
            store.close().await;
            writeln!(out, "{}", created.plaintext).map_err(write_failed)?;
            eprintln!(
                "created {} key {} ({:?}); it is shown this once",
                created.role,
                created.id,
                created.name.as_str()
            );
        }
        KeysCommand::List { json, db } => {
            let store = open_existing(&db.db).await?;
            let keys = store.list_keys().await?;
            store.close().await;
            if json {
                let text = serde_json::to_string_pretty(&keys)
                    .map_err(|e| Failure::Runtime(e.to_string()))?;
                writeln!(out, "{text}").map_err(write_failed)?;
            } else {
                writeln!(
                    out,
                    "{:>4}  {:<8}  {:<20}  {:<20}  name",
                    "id", "role", "created", "revoked"
                )
                .map_err(write_failed)?;
                for key in keys {
                    let revoked = key.revoked_at_ms.map_or_else(|| "-".to_owned(), utc);
                    writeln!(
                        out,
                        "{:>4}  {:<8}  {:<20}  {:<20}  {}",
                        key.id.0,
                        key.role.as_str(),
                        utc(key.created_at_ms),
                        revoked,
                        key.name
                    )
                    .map_err(write_failed)?;
                }
            }
        }
        KeysCommand::Revoke { id, db } => {
            let store = open_existing(&db.db).await?;
            let revoked = store.revoke_key(KeyId(id)).await?;
            store.close().await;
            if revoked {
                eprintln!("revoked key {id}");
            } else {
                eprintln!("key {id} was already revoked");
            }
        }
    }
    Ok(())
}

/// Unix milliseconds as `YYYY-MM-DDTHH:MM:SSZ` (UTC): the API's RFC 3339 at whole
/// seconds, so the table's columns line up.
fn utc(ms: i64) -> String {
    teslacharge::store::rfc3339(ms - ms.rem_euclid(1000))
}
