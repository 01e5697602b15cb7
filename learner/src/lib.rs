//! The PPL-rs learner: PPO plus the PPL-Net estimator losses on faer.
//!
//! One update reads like rsl_rl's: [`ppo::PplTrainer::update`] evaluates the critic on the
//! batch, computes GAE returns ([`gae`]), then runs epochs × minibatches of the composite
//! loss ([`losses`]) with Adam ([`optim`]) and the adaptive-KL learning rate, and reports
//! [`ppo::UpdateStats`].

pub mod bench;
pub mod buffer;
pub mod checkpoint;
pub mod cli;
pub mod curriculum;
pub mod diagnose;
pub mod distribution;
pub mod gae;
pub mod link;
pub mod losses;
pub mod metrics;
pub mod nn;
pub mod onnx;
pub mod optim;
pub mod plot;
pub mod ppo;
pub mod router;
pub mod run_checkpoint;
pub mod train;
pub mod train_log;
pub mod transport_bench;
