//! The `teslacharge` command line. Logic lives in the library; this file parses
//! arguments, sets up logging (to standard error, so standard output stays for results)
//! and maps errors to exit codes: 0 success, 1 failure, 2 bad input or usage.

mod cli;

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use tracing_subscriber::EnvFilter;

/// TeslaCharge: robotic EV charging with impedance control tuned from human haptic data.
#[derive(Debug, Parser)]
#[command(name = "teslacharge", version, about, long_about = None)]
struct Cli {
    /// Log filter (tracing's EnvFilter syntax); `RUST_LOG` overrides it.
    #[arg(long, global = true, default_value = "info")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Derive impedance parameters from human haptic data (a Table I or recordings).
    #[command(subcommand)]
    Calibrate(cli::calibrate::CalibrateCommand),
    /// Simulate the station: one charge, or a batch of them, with the control core in the loop.
    #[command(subcommand)]
    Sim(cli::sim::SimCommand),
    /// Manage the API keys in the station's database (default `teslacharge.db`).
    #[command(subcommand)]
    Keys(cli::keys::KeysCommand),
    /// Run the station service: the REST/WebSocket API and the dashboard over the stations'
    /// supervisors (`--sim` adds a simulated station).
    Serve(cli::service::ServiceArgs),
    /// Export a session's telemetry (CSV or JSON) from the station's database.
    Export(cli::export::ExportArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(&cli.log));
    // Colour only on a terminal: a log file or a journal gets plain text.
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    match cli.command {
        Command::Calibrate(cmd) => cli::calibrate::run(cmd),
        Command::Sim(cmd) => cli::sim::run_command(cmd),
        Command::Keys(cmd) => cli::keys::run(cmd),
        Command::Export(args) => cli::export::run(&args),
        Command::Serve(args) => cli::service::run(&args),
    }
}
