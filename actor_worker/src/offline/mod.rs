//! The offline tools: a trained policy on simulated courses, no learner, no bus. Each is a
//! subcommand of `actor_worker` (or, for [`diagnose`], of `learner`, which holds the feature
//! encoder that z_l needs).
//!
//! - [`eval`]: the paper's success-rate protocol through flat and stairs tunnels
//!   (`actor_worker eval`);
//! - [`compare`]: several policies' evaluations side by side, the paper's Fig. 5A
//!   (`actor_worker compare`);
//! - [`mix_report`]: the policy on its run's training mix at the curriculum's levels
//!   (`actor_worker mix`);
//! - [`scene`]: one episode through a tunnel recorded as a 3D scene for Foxglove
//!   (`actor_worker record`);
//! - [`diagnose`]: the estimator diagnostics of Fig. 6 (`learner diagnose`).

pub mod compare;
pub mod diagnose;
pub mod eval;
pub mod mix_report;
pub mod scene;
