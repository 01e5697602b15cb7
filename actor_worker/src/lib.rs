//! The PPL-rs rollout worker: rapier Go2 worlds, observations, rewards, batched environments,
//! and the link to the learner over Zenoh.
//!
//! - [`sim`]: robot description, rapier world, PD actuators; [`sim_robot`]: the simulated Go2
//!   on the robot's own low-level messages (SPEC §7).
//! - [`env`]: commands, observations, rewards, batched environments, scans, curriculum,
//!   domain randomization; [`terrain`]: the crawl-space courses of Table II.
//! - [`worker`]: the worker process loop; [`link`]: its Zenoh entities.
//! - [`eval`]: the paper's success-rate protocol; [`scene`]: one episode recorded as a 3D
//!   scene for Foxglove; [`diagnose`]: the estimator diagnostics of Fig. 6.
//! - [`cli`]: the `actor_worker` command line; [`bench`]: its benchmark.

pub mod bench;
pub mod cli;
pub mod diagnose;
pub mod env;
pub mod eval;
pub mod link;
pub mod mix_report;
pub mod scene;
pub mod sim;
pub mod sim_robot;
pub mod terrain;
pub mod worker;
