//! The run's two curricula, and a map of where each part lives.
//!
//! - **Regularization curriculum** (§III-C 4's penalties scaled up over training):
//!   [`regularization_scale`], here because both roles need it: workers apply it to the
//!   rewards of a policy's steps, the learner logs it.
//! - **Terrain curriculum** (§III-D, legged_gym's): each environment's level moves in the
//!   worker, by the rule of `actor_worker::env::curriculum` (promote on crossing, demote on
//!   walking less than half of what was asked); `actor_worker::terrain::LevelScale` maps a
//!   level to a terrain difficulty (entry levels, then Table II's range); workers send their
//!   level counts with every chunk ([`crate::wire::CurriculumLevels`]); the learner sums
//!   them (`learner::curriculum::RunCurriculum`) into its checkpoint and every weights
//!   message, so that a resumed run's workers draw their levels where the run was. The
//!   sizes are [`crate::config::SimConfig`]'s `curriculum_levels` and
//!   `curriculum_entry_levels`.

use crate::config::RewardConfig;

/// The regularization scale for a policy of `policy_version` (one version per learner
/// iteration): linear from `reward.regularization_initial_scale` to 1 over
/// `reward.regularization_ramp_iterations` (0: always 1), then 1. Workers apply it to the
/// rewards of the steps that policy takes, so it follows the learner exactly, across
/// restarts too.
pub fn regularization_scale(reward: &RewardConfig, policy_version: u64) -> f32 {
    if reward.regularization_ramp_iterations == 0 {
        return 1.0;
    }
    let progress =
        (policy_version as f64 / f64::from(reward.regularization_ramp_iterations)).min(1.0);
    let initial = f64::from(reward.regularization_initial_scale);
    (initial + (1.0 - initial) * progress) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regularization_scale_ramps_linearly_then_holds_at_one() {
        let off = RewardConfig::paper();
        assert_eq!(regularization_scale(&off, 0), 1.0);
        assert_eq!(regularization_scale(&off, 10_000), 1.0);
        let ramp = RewardConfig {
            regularization_initial_scale: 0.2,
            regularization_ramp_iterations: 100,
            ..RewardConfig::paper()
        };
        assert!((regularization_scale(&ramp, 0) - 0.2).abs() < 1e-6);
        assert!((regularization_scale(&ramp, 50) - 0.6).abs() < 1e-6);
        assert_eq!(regularization_scale(&ramp, 100), 1.0);
        assert_eq!(regularization_scale(&ramp, 5_000), 1.0);
    }
}
