//! Environments over the simulator: commands, observations, rewards, batched stepping.
//!
//! - [`BatchedEnv`]: N worlds stepped with an N × 12 action matrix into preallocated
//!   buffers ([`StepOutput`]), auto-reset, time-outs flagged apart from terminations.
//! - [`observe`](write_proprioception): o_p (built by [`common::proprioception`], as on the
//!   robot) and the privileged state, per [`common::layout`].
//! - [`reward`]: every term of Table I and eq. 8–10, one function each, weights from
//!   [`common::config::RewardConfig`].
//! - [`CommandSampler`]: velocity commands, resampled within episodes.
//! - [`EpisodeSummary`]: per-term episode statistics for the trainer's logs.
//! - [`scan`]: the privileged views (polar point clouds eq. 4–6, Cartesian points, elevation
//!   map); [`curriculum`]: the terrain curriculum; [`randomize`]: Table III and pushes.
//! - [`env_steps_per_s`], [`env_steps_per_s_crawl`], [`env_steps_per_s_crawl_view`],
//!   [`scan_us`]: single-thread benchmarks.

mod batch;
mod bench;
mod command;
pub mod curriculum;
mod episode;
mod observe;
pub mod randomize;
mod reset;
pub mod reward;
pub mod scan;
mod slot;
#[cfg(test)]
mod symmetry_tests;
mod termination;

pub use batch::{BatchedEnv, StepOutput};
pub use bench::{env_steps_per_s, env_steps_per_s_crawl, env_steps_per_s_crawl_view, scan_us};
pub use command::HEADING_GAIN;
pub use command::{Command, CommandSampler};
pub use common::proprioception::{ProprioHistory, ACTION_CLIP};
pub use episode::{CourseOutcome, EpisodeEnd, EpisodeSummary, FinishedEpisode};
pub use observe::{write_privileged, write_proprioception, BaseFrameMotion};
pub use reset::{standing_base_height_m, RESET_DROP_HEIGHT_M};
pub use reward::{RewardInputs, RewardTerm, RewardTracker, TermValues, NUM_REWARD_TERMS};

use crate::sim::SimError;
use common::config::ConfigError;

/// Why a batch of environments could not be built or stepped.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// A batch needs at least one environment.
    #[error("a batch needs at least one environment")]
    NoEnvironments,
    /// The configuration is out of range.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The simulator could not build a world.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The worker thread pool could not be started.
    #[error("cannot start the environment thread pool: {0}")]
    ThreadPool(String),
    /// The action matrix has the wrong length.
    #[error("actions: expected {expected} values (N × 12), got {actual}")]
    ActionShape {
        /// N × 12.
        expected: usize,
        /// What was passed.
        actual: usize,
    },
    /// An action is NaN or infinite.
    #[error("non-finite action for environment {env}")]
    NonFiniteAction {
        /// The first environment with a non-finite action.
        env: usize,
    },
    /// An environment index past the batch.
    #[error("no environment {env} in a batch of {num_envs}")]
    EnvIndex {
        /// The index asked for.
        env: usize,
        /// N.
        num_envs: usize,
    },
    /// A curriculum handed to the batch has a level past this run's levels.
    #[error("curriculum level {level} does not exist: this run has {num_levels} levels")]
    CurriculumLevel {
        /// The level found.
        level: usize,
        /// Levels of this run (entry levels plus Table II's).
        num_levels: usize,
    },
}
