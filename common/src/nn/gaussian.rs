//! The actor's diagonal Gaussian: N(μ, diag(σ²)) with a learned, state-independent log σ
//! (rsl_rl's `ActorCritic`).

use super::Scalar;
use rand::Rng;
use rand_distr::StandardNormal;

/// ½ ln(2π).
pub const HALF_LN_TWO_PI: f64 = 0.918_938_533_204_672_8;

/// log N(action; mean, diag(exp(log_std)²)), summed over the action dimensions.
///
/// # Panics
/// If the three slices differ in length (a programming error).
pub fn gaussian_log_prob<T: Scalar>(action: &[T], mean: &[T], log_std: &[T]) -> T {
    assert!(action.len() == mean.len() && mean.len() == log_std.len());
    let half = T::from_f64(0.5);
    let constant = T::from_f64(HALF_LN_TWO_PI);
    let mut sum = T::ZERO;
    for ((&a, &m), &s) in action.iter().zip(mean).zip(log_std) {
        let z = (a - m) / s.exp();
        sum -= half * z * z + s + constant;
    }
    sum
}

/// Entropy of the diagonal Gaussian, Σⱼ (½ + ½ ln 2π + log σⱼ).
pub fn gaussian_entropy<T: Scalar>(log_std: &[T]) -> T {
    let per_dimension = T::from_f64(0.5 + HALF_LN_TWO_PI);
    log_std
        .iter()
        .fold(T::ZERO, |sum, &s| sum + per_dimension + s)
}

/// Samples `actions[batch, dim] = mean + σ ⊙ ε`, ε ~ N(0, I), and writes each row's
/// log-probability to `log_probs[batch]`. Rows are drawn in order from `rng`, so a seeded
/// rng gives the same actions on every machine.
///
/// # Panics
/// If the slice lengths disagree (a programming error).
pub fn sample_gaussian_actions<R: Rng + ?Sized>(
    mean: &[f32],
    log_std: &[f32],
    rng: &mut R,
    actions: &mut [f32],
    log_probs: &mut [f32],
) {
    let dim = log_std.len();
    assert!(dim > 0 && mean.len() == actions.len() && mean.len() == log_probs.len() * dim);
    for ((mean_row, action_row), log_prob) in mean
        .chunks_exact(dim)
        .zip(actions.chunks_exact_mut(dim))
        .zip(log_probs.iter_mut())
    {
        let mut sum = 0.0_f64;
        for ((&m, &s), a) in mean_row.iter().zip(log_std).zip(action_row.iter_mut()) {
            let noise: f32 = rng.sample(StandardNormal);
            *a = m + s.exp() * noise;
            sum -= 0.5 * f64::from(noise) * f64::from(noise) + f64::from(s) + HALF_LN_TWO_PI;
        }
        *log_prob = sum as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn log_prob_of_standard_normal_at_zero() {
        let lp = gaussian_log_prob(&[0.0_f64, 0.0], &[0.0, 0.0], &[0.0, 0.0]);
        assert!((lp + 2.0 * HALF_LN_TWO_PI).abs() < 1e-12);
        // σ = e, x − μ = e: each dim −½ − 1 − ½ln2π.
        let e = 1.0_f64.exp();
        let lp = gaussian_log_prob(&[e], &[0.0], &[1.0]);
        assert!((lp - (-1.5 - HALF_LN_TWO_PI)).abs() < 1e-12);
    }

    #[test]
    fn sampled_log_probs_match_the_density_and_moments_match() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let batch = 20_000;
        let mean = vec![0.5_f32; batch * 2];
        let log_std = [0.0_f32, (2.0_f32).ln()];
        let mut actions = vec![0.0; batch * 2];
        let mut log_probs = vec![0.0; batch];
        sample_gaussian_actions(&mean, &log_std, &mut rng, &mut actions, &mut log_probs);
        let lp = gaussian_log_prob(&actions[..2], &mean[..2], &log_std);
        assert!((lp - log_probs[0]).abs() < 1e-5);
        let var1: f32 = actions.chunks(2).map(|a| (a[1] - 0.5).powi(2)).sum::<f32>() / batch as f32;
        assert!((var1 - 4.0).abs() < 0.15, "variance {var1}");
    }
}
