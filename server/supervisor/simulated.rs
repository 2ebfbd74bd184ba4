//! How a simulated station reaches its supervisor: behind an interface, like a real one.
//!
//! A real station's backend is a set of addresses; the station task connects the real
//! drivers to them. A simulated station's backend is the same addresses — its simulated
//! controller and FT-150 serve the devices' real protocols on loopback, and the same
//! drivers connect — plus the two things only a simulation has: a car to park with the
//! session's [`Scenario`], and the physical truth (where the plug really is against the
//! socket) for the session's result.
//!
//! The supervisor names no simulator. The service gives it a [`Simulator`] (the
//! `simstation` module's, adapted in `service`), and the station task asks it for a
//! [`SimulatedBay`] the first time it connects — inside the station's own runtime, so the
//! simulated servers run on the station's thread, as the controller of a real station is
//! a computer of its own.

use std::fmt;
use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::Arc;

use crate::bay::{ParkedCar, Scenario};
use crate::devices::{ControllerKind, FtTransport};
use crate::drivers::ur::UrEndpoints;
use crate::frames::{Base, Charger, Pose, Socket};

use super::station::FtLink;

/// A future that a trait object can return.
pub type BoxFuture<'a, T> = Pin<Box<dyn Future<Output = T> + Send + 'a>>;

/// What a simulated station refused, with its own message.
pub type SimulatedError = Box<dyn std::error::Error + Send + Sync>;

/// A simulated station's physical model (the socket's, the arm's and the car's uncertain
/// parameters) as a model file: read and checked against the simulator's parameters when
/// the configuration was loaded, parsed again by the simulator that starts the station.
/// The supervisor names no simulator, so it carries the file rather than the model.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelFile {
    /// Where it was read from (for messages).
    pub path: PathBuf,
    /// Its TOML.
    pub text: Arc<str>,
}

/// Where a simulated station's devices listen.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SimDevices {
    /// The UR controller's interfaces.
    pub ur: UrEndpoints,
    /// The FT-150, on the transport the station prefers (its serial line when served).
    pub ft: FtLink,
    /// The EVSE's Modbus TCP server.
    pub evse: SocketAddr,
}

/// What only a simulation knows about the charging: the car's battery and whether a
/// power pin ever broke under load.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ChargingTruth {
    /// The car's state of charge (%), if a car is parked.
    pub soc_pct: Option<f64>,
    /// How many times a power pin broke with current flowing, since the station started.
    pub broke_under_load: u32,
}

/// Starts simulated stations.
pub trait Simulator: Send + Sync + fmt::Debug {
    /// A simulated station of that controller generation, serving its FT-150 that way, on
    /// `model` (`None`: the simulator's default model).
    fn start(
        &self,
        kind: ControllerKind,
        ft: FtTransport,
        model: Option<ModelFile>,
    ) -> BoxFuture<'static, Result<Box<dyn SimulatedBay>, SimulatedError>>;
}

/// A running simulated station.
pub trait SimulatedBay: Send + Sync {
    /// Where its devices listen.
    ///
    /// # Errors
    /// It serves no FT-150.
    fn devices(&self) -> Result<SimDevices, SimulatedError>;

    /// The car's battery and the power pins' history, now.
    fn charging_truth(&self) -> ChargingTruth;

    /// Parks `car`, whose socket differs from `estimate` as `scenario` says.
    fn park<'a>(
        &'a self,
        estimate: &'a Pose<Base, Socket>,
        scenario: &'a Scenario,
        car: &'a ParkedCar,
    ) -> BoxFuture<'a, Result<(), SimulatedError>>;

    /// The robot's TCP in the true socket's frame, where the car holds it unloaded: the
    /// charger's error as the robot itself would measure it against a perfect camera (the
    /// paper's final angle errors, and what `sim run` reports). A seated plug is aligned
    /// with its sleeve; the TCP is not, by the give of the arm and of the car's mount.
    fn socket_from_tcp(&self) -> Pose<Socket, Charger>;

    /// Stops its servers and its physics.
    fn shutdown(self: Box<Self>) -> BoxFuture<'static, ()>;
}
