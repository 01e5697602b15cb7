//! PPL-rs deployment: the estimator and actor at 50 Hz on a Go2 over Zenoh (SPEC §7).
//!
//! Most of this library has no I/O and is shared by the robot, the simulated robot and log
//! replay:
//! - [`unitree`]: the Go2's `LowState_` / `LowCmd_` DDS messages ([`common::unitree`]:
//!   XCDR1, Unitree's CRC32, the joint ↔ motor table, the wireless remote) and their
//!   conversions to the controller's types;
//! - [`robot_io`]: the low state read from the robot and the motor commands sent to it;
//! - [`controller`]: the 50 Hz policy controller with an injected clock;
//! - [`safety`]: watchdog, soft start, clamps, e-stop and the fault record;
//! - [`weights`]: signed weights, version pinning and rollback;
//! - [`config`]: the deploy section of the run config.
//!
//! and the I/O around it: [`link`] (the Zenoh link to the robot's keys), [`run`] (the
//! deploy process loop on a real clock), [`record`] (the run's MCAP record) and [`bench`]
//! (tick cost and loop timing).

pub mod bench;
pub mod config;
pub mod controller;
pub mod link;
pub mod record;
pub mod robot_io;
pub mod run;
pub mod safety;
pub mod unitree;
pub mod weights;

pub use config::{DeployConfig, DeployConfigError};
pub use controller::{Controller, LowCommandOut, PolicyStep, VelocityCommand};
pub use robot_io::{JointCommand, RobotLowState};
pub use safety::{ControlMode, DampingCause, SafetyEvent, SafetyEventKind};
pub use weights::{
    PolicyStore, SignedWeights, VerifiedPolicy, WeightsRefused, WeightsSigningKey,
    WeightsVerifyingKey,
};
