//! The PPL-rs rollout worker: rapier Go2 worlds, observations, rewards, batched environments,
//! and the link to the learner over Zenoh.
//!
//! - [`sim`]: robot description, rapier world, PD actuators; [`sim_robot`]: the simulated Go2
//!   on the robot's own low-level messages (SPEC §7).
//! - [`env`]: commands, observations, rewards, batched environments, scans, curriculum,
//!   domain randomization; [`terrain`]: the crawl-space courses of Table II.
//! - [`worker`]: the worker process loop; [`link`]: its Zenoh entities.
//! - [`offline`]: the tools that run a trained policy without a learner: the paper's
//!   success-rate protocol (`eval`), the training mix report (`mix_report`), one episode as a
//!   3D scene for Foxglove (`scene`), the estimator diagnostics of Fig. 6 (`diagnose`).
//! - [`cli`]: the `actor_worker` command line; [`bench`]: its benchmark.

pub mod bench;
pub mod cli;
pub mod env;
pub mod link;
pub mod offline;
pub mod sim;
pub mod sim_robot;
pub mod terrain;
pub mod worker;
