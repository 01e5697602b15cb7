//! The single-thread environment benchmark (issue 3): policy steps per second of a batch,
//! including physics, observations, rewards, resets and command sampling.

use super::batch::BatchedEnv;
use crate::sim::RobotDescription;
use common::config::{RewardConfig, SimConfig};
use common::layout::NUM_JOINTS;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::time::Instant;

/// Environment steps (one env, one policy step) per wall-clock second of a
/// [`BatchedEnv`] of `num_envs` embedded Go2s on flat ground, one thread, default configs,
/// for `policy_steps` batch steps under random actions drawn N(0, 1) (the policy's initial
/// action std, SPEC §4). Construction and the first reset are not timed; auto-resets are.
/// Returns 0 if the batch cannot be built (the default configuration always can).
pub fn env_steps_per_s(num_envs: usize, policy_steps: usize, seed: u64) -> f64 {
    let sim_config = SimConfig {
        threads: 1,
        ..SimConfig::default()
    };
    let robot = RobotDescription::go2();
    let Ok(mut batch) = BatchedEnv::new(
        num_envs,
        &sim_config,
        &RewardConfig::default(),
        &robot,
        seed,
    ) else {
        return 0.0;
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_ac71_0f5e_ed00);
    let standard_normal = Normal::new(0.0f32, 1.0).unwrap_or_else(|_| unreachable!());
    let mut actions = vec![0.0; num_envs * NUM_JOINTS];
    let start = Instant::now();
    for _ in 0..policy_steps {
        for action in &mut actions {
            *action = standard_normal.sample(&mut rng);
        }
        if batch.step(&actions).is_err() {
            return 0.0;
        }
    }
    let elapsed_s = start.elapsed().as_secs_f64();
    (num_envs * policy_steps) as f64 / elapsed_s.max(1e-9)
}
