//! Environments over the simulator: commands, observations, rewards, batched stepping.
