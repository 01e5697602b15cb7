//! The PPL-rs rollout worker: rapier Go2 worlds, observations, rewards, batched environments,
//! and the link to the learner over Zenoh.

pub mod env;
pub mod sim;
