//! The velocity-tracking metric exp(−4‖v_xy − v_cmd‖²) (issue 5 §8): what the workers report
//! per episode (`episode/tracking_lin_vel`) and the learner per batch (`tracking_lin_vel`).
//! Fixed, apart from the reward's own σ, so that changing the reward does not change the
//! yardstick runs are compared with.

/// Sharpness of the metric: exp(−[`TRACKING_METRIC_SHARPNESS`] · ‖v_xy − v_cmd‖²), the
/// paper's Table I term at its own σ = 0.25.
pub const TRACKING_METRIC_SHARPNESS: f32 = 4.0;

/// The metric for one step: planar base velocity against the planar command, both in the base
/// frame (m/s).
pub fn tracking_metric(base_lin_vel_xy_m_s: [f32; 2], command_xy_m_s: [f32; 2]) -> f32 {
    let error_x = base_lin_vel_xy_m_s[0] - command_xy_m_s[0];
    let error_y = base_lin_vel_xy_m_s[1] - command_xy_m_s[1];
    (-TRACKING_METRIC_SHARPNESS * (error_x * error_x + error_y * error_y)).exp()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perfect_tracking_is_one_and_standing_under_one_metre_per_second_is_exp_minus_four() {
        assert_eq!(tracking_metric([0.3, -0.2], [0.3, -0.2]), 1.0);
        assert!((tracking_metric([0.0, 0.0], [1.0, 0.0]) - (-4.0f32).exp()).abs() < 1e-7);
        assert!((tracking_metric([0.5, 0.5], [0.0, 0.0]) - (-2.0f32).exp()).abs() < 1e-7);
    }
}
