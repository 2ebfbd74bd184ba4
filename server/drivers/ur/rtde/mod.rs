//! RTDE, UR's Real-Time Data Exchange (TCP 30004): the robot's state out at the
//! controller's rate, input registers in.
//!
//! The split follows `slowtec/tokio-modbus` (`frame/`, `codec/`, `client/`) and
//! `tokio-rs/mini-redis` (`frame.rs` apart from `connection.rs`):
//!
//! * [`value`], [`codec`], [`variables`], [`registers`] — pure: bytes ⇄ packages, typed
//!   values, the variable table, the register layout shared with the control script. No
//!   I/O, no tokio; the simulated controller (`simstation::rtde_server`) uses the same
//!   codec from the other side.
//! * [`state`] — the typed [`RobotState`] the supervisor reads.
//! * [`client`] — the actor that owns the TCP connection, and its [`RtdeHandle`].
//!
//! Sources for the wire facts: UR's RTDE guide, `UniversalRobots/RTDE_Python_Client_Library`
//! (`rtde/rtde.py`, `rtde/serialize.py`) and `UniversalRobots/Universal_Robots_Client_Library`
//! (`src/rtde/*.cpp`, `include/ur_client_library/rtde/*.h`), read for facts; each module
//! names the file it relies on.

pub mod client;
pub mod codec;
pub mod registers;
pub mod state;
pub mod value;
pub mod variables;

pub use client::{
    Backoff, LinkStatus, RtdeConfig, RtdeError, RtdeHandle, RtdeStats, SessionInfo, connect,
    connect_with_retry,
};
pub use codec::{ControllerVersion, ProtocolVersion};
pub use registers::{RegisterLayout, ScriptCommand};
pub use state::{RobotState, RuntimeState};
pub use value::{Value, ValueType};
