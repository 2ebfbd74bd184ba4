//! `teslacharge sim serve`: the simulated station alone, on the devices' own protocols.

use std::io::Write as _;
use std::net::IpAddr;
use std::process::ExitCode;

use teslacharge::devices::{ControllerKind, FtTransport};
use teslacharge::simstation::station::{Fault, Ports, SimStation, SimStationConfig};

use super::sim::{ControllerArg, FtLatencyArg, ModelArg, ScenarioArgs};

/// `sim serve` arguments.
#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// Address every port is bound on (any 127.x.y.z keeps the standard ports free for
    /// other services on 127.0.0.1).
    #[arg(long, default_value = "127.0.0.1")]
    pub host: IpAddr,
    /// RTDE port (0: ephemeral).
    #[arg(long, default_value_t = Ports::STANDARD.rtde)]
    pub rtde_port: u16,
    /// Primary interface port.
    #[arg(long, default_value_t = Ports::STANDARD.primary)]
    pub primary_port: u16,
    /// Secondary interface port.
    #[arg(long, default_value_t = Ports::STANDARD.secondary)]
    pub secondary_port: u16,
    /// Dashboard server port.
    #[arg(long, default_value_t = Ports::STANDARD.dashboard)]
    pub dashboard_port: u16,
    /// The URCap's FT stream port.
    #[arg(long, default_value_t = Ports::STANDARD.ft_stream)]
    pub ft_stream_port: u16,
    /// The URCap's FT command port.
    #[arg(long, default_value_t = Ports::STANDARD.ft_command)]
    pub ft_command_port: u16,
    /// The EVSE's Modbus TCP port (502 is the standard; below 1024 needs privileges, 0:
    /// ephemeral).
    #[arg(long, default_value_t = Ports::STANDARD.evse)]
    pub evse_port: u16,
    /// The fault-injection control port (one command per line).
    #[arg(long, default_value_t = 0)]
    pub control_port: u16,
    /// Controller generation: CB3 (UR10, 125 Hz) or e-Series (UR10e, 500 Hz).
    #[arg(long, value_enum, default_value = "cb3")]
    pub controller: ControllerArg,
    /// How the FT-150 is served: its serial line on a pseudo-terminal, the URCap's TCP
    /// streams, or both.
    #[arg(long, value_enum, default_value = "both")]
    pub ft: FtArg,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    #[command(flatten)]
    pub model: ModelArg,
    // On either transport: the URCap reads the same serial line.
    #[command(flatten)]
    pub ft_latency: FtLatencyArg,
    /// Fault: the FT-150 sends nothing.
    #[arg(long)]
    pub ft_silent: bool,
    /// Fault: the first N serial frames carry a wrong CRC.
    #[arg(long, value_name = "N")]
    pub ft_corrupt: Option<u32>,
    /// Fault: the FT-150 powers up streaming (left so by an earlier process).
    #[arg(long)]
    pub ft_left_streaming: bool,
    /// Fault: the robot starts in a protective stop.
    #[arg(long)]
    pub protective_stop: bool,
    /// Fault: every friction coefficient times this (a jammed socket: 3–5).
    #[arg(long, value_name = "SCALE")]
    pub friction_scale: Option<f64>,
    /// Fault: the latch is broken.
    #[arg(long)]
    pub no_latch: bool,
    /// Fault: the car's control pilot is shorted to PE (state E).
    #[arg(long)]
    pub cp_short: bool,
    /// Fault: the EVSE is faulted (state F).
    #[arg(long)]
    pub evse_fault: bool,
    /// Fault: the EVSE's meter does not answer.
    #[arg(long)]
    pub meter_lost: bool,
    /// Fault: the car never asks for power (it stays in state B).
    #[arg(long)]
    pub car_never_asks: bool,
}

/// How the FT-150 is served.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum FtArg {
    /// Its serial line (a pseudo-terminal).
    Serial,
    /// The Robotiq URCap's TCP streams.
    Tcp,
    /// Both.
    Both,
}

/// Runs the station until Ctrl-C or SIGTERM. Prints one JSON line with every address
/// on standard output once serving; logs go to standard error. Exit codes: 0 after a
/// clean shutdown, 1 when it cannot start, 2 for bad arguments.
pub fn run(args: &ServeArgs) -> ExitCode {
    let cfg = match config(args) {
        Ok(c) => c,
        Err(e) => {
            let _ = writeln!(std::io::stderr(), "teslacharge sim serve: {e}");
            return ExitCode::from(2);
        }
    };
    let runtime = match tokio::runtime::Runtime::new() {
        Ok(r) => r,
        Err(e) => {
            let _ = writeln!(std::io::stderr(), "teslacharge sim serve: no runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    runtime.block_on(async move {
        let station = match SimStation::start(cfg).await {
            Ok(s) => s,
            Err(e) => {
                let _ = writeln!(std::io::stderr(), "teslacharge sim serve: {e}");
                return ExitCode::FAILURE;
            }
        };
        match serde_json::to_string(station.addresses()) {
            Ok(line) => {
                let mut out = std::io::stdout().lock();
                let _ = writeln!(out, "{line}");
                let _ = out.flush();
            }
            Err(e) => tracing::error!("cannot print the addresses: {e}"),
        }
        tracing::info!("simulated station serving; Ctrl-C or SIGTERM stops it");
        super::shutdown_signal().await;
        tracing::info!("shutting down");
        station.shutdown().await;
        ExitCode::SUCCESS
    })
}

fn config(args: &ServeArgs) -> Result<SimStationConfig, String> {
    let kind = match args.controller {
        ControllerArg::Cb3 => ControllerKind::Cb3,
        ControllerArg::ESeries => ControllerKind::ESeries,
    };
    let mut cfg = SimStationConfig::ephemeral(kind);
    cfg.host = args.host;
    cfg.ports = Ports {
        rtde: args.rtde_port,
        primary: args.primary_port,
        secondary: args.secondary_port,
        dashboard: args.dashboard_port,
        ft_stream: args.ft_stream_port,
        ft_command: args.ft_command_port,
        evse: args.evse_port,
        control: args.control_port,
    };
    cfg.ft = match args.ft {
        FtArg::Serial => FtTransport::Serial,
        FtArg::Tcp => FtTransport::Tcp,
        FtArg::Both => FtTransport::Both,
    };
    cfg.scenario = args.scenario.scenario()?;
    args.model.load()?.apply(&mut cfg.world);
    cfg.ft_line_latency = std::time::Duration::from_secs_f64(args.ft_latency.seconds()?);
    cfg.ft_left_streaming = args.ft_left_streaming;
    if args.ft_silent {
        cfg.faults.push(Fault::FtSilent(true));
    }
    if let Some(n) = args.ft_corrupt {
        cfg.faults.push(Fault::FtCorruptFrames(n));
    }
    if args.protective_stop {
        cfg.faults.push(Fault::ProtectiveStop);
    }
    if let Some(k) = args.friction_scale {
        if !(k.is_finite() && (0.0..=100.0).contains(&k)) {
            return Err(format!("--friction-scale must be in [0, 100], got {k}"));
        }
        cfg.faults.push(Fault::FrictionScale(k));
    }
    if args.no_latch {
        cfg.faults.push(Fault::Latch(false));
    }
    for (on, fault) in [
        (args.cp_short, Fault::CpShort(true)),
        (args.evse_fault, Fault::EvseFault(true)),
        (args.meter_lost, Fault::MeterLost(true)),
        (args.car_never_asks, Fault::CarNeverAsks(true)),
    ] {
        if on {
            cfg.faults.push(fault);
        }
    }
    Ok(cfg)
}
