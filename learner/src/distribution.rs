//! The diagonal Gaussian policy head: log-probability and entropy gradients, and the KL
//! divergence between the rollout policy and the current one.
//!
//! With σ = exp(s):
//! - log π(a) = Σⱼ −(aⱼ − μⱼ)² / (2σⱼ²) − sⱼ − ½ ln 2π, so
//!   ∂/∂μⱼ = (aⱼ − μⱼ)/σⱼ² and ∂/∂sⱼ = (aⱼ − μⱼ)²/σⱼ² − 1;
//! - H = Σⱼ ½ + ½ ln 2π + sⱼ, so ∂H/∂sⱼ = 1;
//! - KL(old ‖ new) = Σⱼ sⱼ − s_oldⱼ + (σ_oldⱼ² + (μ_oldⱼ − μⱼ)²) / (2σⱼ²) − ½ (rsl_rl's
//!   `approx_kl` for the adaptive learning rate).

use common::nn::Scalar;
pub use common::nn::{gaussian_entropy, gaussian_log_prob};

/// Adds `weight × ∂ log π(action)/∂μ` to `mean_grad` and `weight × ∂ log π/∂s` to
/// `log_std_grad`.
///
/// # Panics
/// If the slices differ in length (a programming error).
pub fn accumulate_log_prob_gradient<T: Scalar>(
    action: &[T],
    mean: &[T],
    log_std: &[T],
    weight: T,
    mean_grad: &mut [T],
    log_std_grad: &mut [T],
) {
    assert!(action.len() == mean.len() && mean.len() == log_std.len());
    for j in 0..action.len() {
        let inverse_variance = (-(log_std[j] + log_std[j])).exp();
        let difference = action[j] - mean[j];
        mean_grad[j] += weight * difference * inverse_variance;
        log_std_grad[j] += weight * (difference * difference * inverse_variance - T::ONE);
    }
}

/// KL(N(old_mean, old_std²) ‖ N(mean, exp(log_std)²)), summed over dimensions.
///
/// # Panics
/// If the slices differ in length (a programming error).
pub fn gaussian_kl<T: Scalar>(old_mean: &[T], old_std: &[T], mean: &[T], log_std: &[T]) -> T {
    assert!(
        old_mean.len() == mean.len()
            && old_std.len() == log_std.len()
            && mean.len() == log_std.len()
    );
    let half = T::from_f64(0.5);
    let mut sum = T::ZERO;
    for j in 0..mean.len() {
        let variance = (log_std[j] + log_std[j]).exp();
        let difference = old_mean[j] - mean[j];
        sum += log_std[j] - old_std[j].ln()
            + (old_std[j] * old_std[j] + difference * difference) / (variance + variance)
            - half;
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_prob_and_entropy_gradients_match_finite_differences() {
        let action = [0.3_f64, -1.2, 2.0];
        let mean = [0.1_f64, -0.4, 1.1];
        let log_std = [-0.3_f64, 0.2, 0.7];
        let mut mean_grad = [0.0; 3];
        let mut log_std_grad = [0.0; 3];
        accumulate_log_prob_gradient(
            &action,
            &mean,
            &log_std,
            1.0,
            &mut mean_grad,
            &mut log_std_grad,
        );
        let h = 1e-6;
        for j in 0..3 {
            let mut plus = mean;
            plus[j] += h;
            let mut minus = mean;
            minus[j] -= h;
            let numeric = (gaussian_log_prob(&action, &plus, &log_std)
                - gaussian_log_prob(&action, &minus, &log_std))
                / (2.0 * h);
            assert!((numeric - mean_grad[j]).abs() < 1e-7, "μ {j}");
            let mut plus = log_std;
            plus[j] += h;
            let mut minus = log_std;
            minus[j] -= h;
            let numeric = (gaussian_log_prob(&action, &mean, &plus)
                - gaussian_log_prob(&action, &mean, &minus))
                / (2.0 * h);
            assert!((numeric - log_std_grad[j]).abs() < 1e-7, "s {j}");
            let numeric = (gaussian_entropy(&plus) - gaussian_entropy(&minus)) / (2.0 * h);
            assert!((numeric - 1.0).abs() < 1e-7, "entropy {j}");
        }
    }

    #[test]
    fn kl_is_zero_for_equal_policies_and_matches_the_closed_form() {
        let mean = [0.5_f64, -0.5];
        let log_std = [0.1_f64, -0.2];
        let std = [0.1_f64.exp(), (-0.2_f64).exp()];
        assert!(gaussian_kl(&mean, &std, &mean, &log_std).abs() < 1e-12);
        // 1-D: KL(N(0,1) ‖ N(1, e²)) = 1 + (1 + 1)/(2e²) − ½.
        let expected = 1.0 + 2.0 / (2.0 * 1.0_f64.exp().powi(2)) - 0.5;
        assert!((gaussian_kl(&[0.0], &[1.0], &[1.0], &[1.0]) - expected).abs() < 1e-12);
    }
}
