//! The PPL-rs learner: PPO plus the PPL-Net estimator losses on faer.
