//! Reward weights and parameters (Table I, eq. 8–10). Each weight multiplies its term; the
//! weighted sum is scaled by the policy dt (common practice, SPEC §5). The defaults are
//! Table I ([`RewardConfig::paper`]).

use super::ConfigError;
use serde::{Deserialize, Serialize};

/// Weights and shape parameters of every reward term.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// exp(−‖v_xy − v_cmd‖²/σ) tracking, Table I. Default 1.0.
    pub tracking_lin_vel: f32,
    /// exp(−(ω_z − ω_cmd)²/σ) tracking, Table I. Default 0.8.
    pub tracking_ang_vel: f32,
    /// Tracking sharpness: the paper's exp(−4 x²) is σ = 0.25. Default 0.25.
    pub tracking_sigma: f32,
    /// Progress along the commanded direction, clamp(v_xy·v_cmd/‖v_cmd‖², 0, 1), not in
    /// Table I: Table I's exp(−4‖v − v_cmd‖²) pays a robot that stands exp(−4‖v_cmd‖²) (0.37
    /// at 0.5 m/s), enough to make standing in front of a low tunnel beat crawling through it
    /// once collisions cost (BENCHMARKS.md, issue 16); this term pays standing nothing.
    /// Default 0 (off).
    pub tracking_progress: f32,
    /// Leg collision step penalty (eq. 8). Default −2.5.
    pub collision_leg: f32,
    /// A foot contact counts as an eq. 8 collision only when its contact force points more
    /// than this far from straight up (rad): stubbing a riser or pressing on a wall or the
    /// ceiling, not standing (with μ ≤ 1 a supporting foot stays within 45°). Default 60°
    /// (π/3).
    pub foot_collision_min_angle_rad: f32,
    /// Body collision penalty (eq. 9). Default −2.5.
    pub collision_body: f32,
    /// λ₁, λ₂, λ₃ of eq. 9 (head, base, hips); not given by the paper. Default 1.0 each:
    /// a saturated force term weighs as much as one collision state.
    pub collision_force_lambda: [f32; 3],
    /// μ₁, μ₂, μ₃ of eq. 9 (1/N); not given by the paper. Default 0.05 each: the force
    /// term reaches 63 % of λ at 20 N, about a tenth of the Go2's weight.
    pub collision_force_mu_per_n: [f32; 3],
    /// Post-collision velocity reward (eq. 10). Default 5.0.
    pub post_collision_velocity: f32,
    /// Δt after escaping during which eq. 10 still rewards (s). Default 0.04.
    pub post_collision_escape_s: f32,
    /// Eq. 10's "stuck": a body collision while the base speed along the command direction
    /// is below this fraction of the commanded speed. Default 0.2.
    pub post_collision_stuck_progress_ratio: f32,
    /// Action rate ‖a_t − a_{t−1}‖². Default −0.06.
    pub action_rate: f32,
    /// Action acceleration ‖a_t − 2a_{t−1} + a_{t−2}‖². Default −0.05.
    pub action_acceleration: f32,
    /// Joint torques ‖τ‖². Default −1e-4.
    pub joint_torques: f32,
    /// Joint velocities ‖q̇‖². Default −6e-4.
    pub joint_velocities: f32,
    /// Joint accelerations ‖q̈‖². Default −2e-7.
    pub joint_accelerations: f32,
    /// Base xy angular velocity ‖ω_xy‖². Default −0.03.
    pub ang_vel_xy: f32,
    /// Base z linear velocity v_z². Default −3.0.
    pub lin_vel_z: f32,
    /// Projected gravity xy ‖g_xy‖². Default −1.0.
    pub projected_gravity_xy: f32,
    /// Foot slip: Σ over feet in contact of ‖v_foot,xy‖². Default −0.5.
    pub foot_slip: f32,
    /// Feet air time (legged_gym), not in Table I: a flat-ground aid, off by default (0);
    /// legged_gym uses +1.0.
    pub feet_air_time: f32,
    /// Air time a swing must exceed to earn the feet-air-time term (s). Default 0.5.
    pub feet_air_time_target_s: f32,
    /// Base height (h − h*)² (legged_gym), not in Table I: a flat-ground aid, off by default
    /// (0); a negative weight turns it on.
    pub base_height: f32,
    /// Target of the base-height term (m). Default 0.30.
    pub base_height_target_m: f32,
    /// Termination penalty (legged_gym's and Isaac Lab's `termination`), not in Table I:
    /// weight of a term that is 1 on the step an episode ends by falling or flipping (not by
    /// time-out), times dt like every term (−200 costs 4 per fall). Without it, once the
    /// collision and regularization penalties outweigh the tracking terms the value of living
    /// is negative and falling at once pays: runs on the crawl mix then fall in 90 % of the
    /// episodes and lose their curriculum (BENCHMARKS.md, issue 16). Default 0 (off).
    pub termination: f32,
    /// Clip each step's weighted sum at zero (legged_gym's `only_positive_rewards`): falling
    /// at once never pays, as it can while the penalties outweigh the tracking terms. With
    /// Table I's weights and σ = 1 actions the clipped sum is zero almost everywhere at the
    /// start and nothing is learned (BENCHMARKS.md), so it is off by default.
    pub only_positive_rewards: bool,
    /// Regularization curriculum: the regularization penalties of the paper's §III-C 4
    /// (action rate through foot slip; not the task, collision or post-collision terms) are
    /// multiplied by a scale that rises linearly from `regularization_initial_scale` at
    /// policy version 0 to 1 at `regularization_ramp_iterations` ([`crate::curriculum::regularization_scale`];
    /// Hwangbo et al. 2019, Isaac Lab's `modify_reward_weight`). With σ = 1 exploration the
    /// full Table I penalties outweigh the tracking terms by ≈ 3× and falling at once pays;
    /// a small early scale lets the gait appear first. Default 0.1 ([`RewardConfig::paper`]:
    /// 1.0, Table I throughout).
    pub regularization_initial_scale: f32,
    /// Policy versions (learner iterations) over which the regularization scale reaches 1;
    /// 0 turns the curriculum off. Default 1500 ([`RewardConfig::paper`]: 0).
    pub regularization_ramp_iterations: u32,
}

impl Default for RewardConfig {
    /// Table I's weights ([`RewardConfig::paper`]) reached through the regularization
    /// curriculum: scale 0.1 at the first policy, 1 (Table I) from iteration 1500 on (the
    /// length of Isaac Lab's rough-terrain training). Without it the flat preset learnt to
    /// stand and to fall on purpose under fast commands (0.52 tracking after 60 min); with
    /// the penalties at 0.1 it tracks 0.7 after 10 min; a ramp over 300 iterations brought
    /// the falling back before the gait was learnt (BENCHMARKS.md).
    fn default() -> Self {
        Self {
            regularization_initial_scale: 0.1,
            regularization_ramp_iterations: 1500,
            ..Self::paper()
        }
    }
}

impl RewardConfig {
    /// Table I of the paper with eq. 8–10, from the first iteration on (no regularization
    /// curriculum).
    pub fn paper() -> Self {
        Self {
            tracking_lin_vel: 1.0,
            tracking_ang_vel: 0.8,
            tracking_sigma: 0.25,
            tracking_progress: 0.0,
            collision_leg: -2.5,
            foot_collision_min_angle_rad: std::f32::consts::FRAC_PI_3,
            collision_body: -2.5,
            collision_force_lambda: [1.0, 1.0, 1.0],
            collision_force_mu_per_n: [0.05, 0.05, 0.05],
            post_collision_velocity: 5.0,
            post_collision_escape_s: 0.04,
            post_collision_stuck_progress_ratio: 0.2,
            action_rate: -0.06,
            action_acceleration: -0.05,
            joint_torques: -1e-4,
            joint_velocities: -6e-4,
            joint_accelerations: -2e-7,
            ang_vel_xy: -0.03,
            lin_vel_z: -3.0,
            projected_gravity_xy: -1.0,
            foot_slip: -0.5,
            feet_air_time: 0.0,
            feet_air_time_target_s: 0.5,
            base_height: 0.0,
            base_height_target_m: 0.30,
            termination: 0.0,
            only_positive_rewards: false,
            regularization_initial_scale: 1.0,
            regularization_ramp_iterations: 0,
        }
    }

    /// Range checks.
    ///
    /// # Errors
    /// [`ConfigError::OutOfRange`] naming the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key: &str, reason: &str| {
            Err(ConfigError::OutOfRange {
                key: format!("reward.{key}"),
                reason: reason.to_owned(),
            })
        };
        if !positive(self.tracking_sigma) {
            return bad("tracking_sigma", "must be positive");
        }
        if !self
            .collision_force_mu_per_n
            .iter()
            .all(|&mu| non_negative(mu))
        {
            return bad("collision_force_mu_per_n", "must be non-negative");
        }
        if !(0.0..=std::f32::consts::PI).contains(&self.foot_collision_min_angle_rad) {
            return bad("foot_collision_min_angle_rad", "must lie in [0, π]");
        }
        if !(self.tracking_progress.is_finite() && self.tracking_progress >= 0.0) {
            return bad(
                "tracking_progress",
                "must be finite and non-negative (a reward)",
            );
        }
        if !self.termination.is_finite() || self.termination > 0.0 {
            return bad("termination", "must be finite and not positive (a penalty)");
        }
        if !(0.0..=1.0).contains(&self.regularization_initial_scale) {
            return bad("regularization_initial_scale", "must lie in [0, 1]");
        }
        if !non_negative(self.post_collision_escape_s) {
            return bad("post_collision_escape_s", "must be non-negative");
        }
        if !non_negative(self.post_collision_stuck_progress_ratio) {
            return bad(
                "post_collision_stuck_progress_ratio",
                "must be non-negative",
            );
        }
        Ok(())
    }
}

/// `v > 0` (false for NaN).
fn positive(v: f32) -> bool {
    v > 0.0
}

/// `v ≥ 0` (false for NaN).
fn non_negative(v: f32) -> bool {
    v >= 0.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_initial_scale_outside_zero_to_one_is_refused() {
        for bad in [-0.1, 1.5, f32::NAN] {
            let config = RewardConfig {
                regularization_initial_scale: bad,
                ..RewardConfig::paper()
            };
            let error = config.validate().expect_err("out of range");
            assert!(error.to_string().contains("regularization_initial_scale"));
        }
    }
}
