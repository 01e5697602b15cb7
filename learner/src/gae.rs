//! Generalised advantage estimation (Schulman et al. 2016) with time-out bootstrapping, as
//! rsl_rl's `RolloutStorage.compute_returns`.
//!
//! Per env, backwards over the steps t of one rollout:
//! - time-out bootstrap: `r_t ← r_t + γ V(s_t)` where the episode was cut by the time limit
//!   (the state was not terminal; rsl_rl approximates V(s_{t+1}) with V(s_t));
//! - TD error: `δ_t = r_t + γ (1 − d_t) V(s_{t+1}) − V(s_t)`, with V(s_T) the bootstrap value
//!   of the state after the last step;
//! - `A_t = δ_t + γ λ (1 − d_t) A_{t+1}`, return `R_t = A_t + V(s_t)`.
//!
//! `d_t` is 1 when the episode ended after step t for any reason (termination or time-out).

/// Shapes of the rollout: arrays are step-major, index `step × num_envs + env`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RolloutShape {
    /// Environments.
    pub num_envs: usize,
    /// Steps per environment.
    pub num_steps: usize,
}

/// Writes advantages and returns `[num_steps × num_envs]`.
///
/// `values` are V(s_t) for every step, `bootstrap_values` V(s_T) per env.
///
/// # Panics
/// If an array length disagrees with `shape` (a programming error).
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
pub fn compute_gae(
    shape: RolloutShape,
    rewards: &[f32],
    values: &[f32],
    bootstrap_values: &[f32],
    dones: &[bool],
    timeouts: &[bool],
    gamma: f32,
    lambda: f32,
    advantages: &mut [f32],
    returns: &mut [f32],
) {
    let RolloutShape {
        num_envs,
        num_steps,
    } = shape;
    let len = num_envs * num_steps;
    assert!(
        rewards.len() == len && values.len() == len && dones.len() == len && timeouts.len() == len
    );
    assert!(bootstrap_values.len() == num_envs && advantages.len() == len && returns.len() == len);
    for env in 0..num_envs {
        let mut advantage = 0.0_f32;
        for step in (0..num_steps).rev() {
            let i = step * num_envs + env;
            let next_value = if step + 1 == num_steps {
                bootstrap_values[env]
            } else {
                values[i + num_envs]
            };
            let reward = if timeouts[i] {
                rewards[i] + gamma * values[i]
            } else {
                rewards[i]
            };
            let not_done = if dones[i] { 0.0 } else { 1.0 };
            let delta = reward + gamma * not_done * next_value - values[i];
            advantage = delta + gamma * lambda * not_done * advantage;
            advantages[i] = advantage;
            returns[i] = advantage + values[i];
        }
    }
}

/// Normalises `values` to zero mean and unit standard deviation (σ + 1e-8), in place.
pub fn normalize_in_place(values: &mut [f32]) {
    if values.is_empty() {
        return;
    }
    let n = values.len() as f64;
    let mean = values.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
    // torch.std is the unbiased estimate.
    let variance = values
        .iter()
        .map(|&v| (f64::from(v) - mean).powi(2))
        .sum::<f64>()
        / (n - 1.0).max(1.0);
    let scale = 1.0 / (variance.sqrt() + 1e-8);
    values
        .iter_mut()
        .for_each(|v| *v = ((f64::from(*v) - mean) * scale) as f32);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_a_hand_computed_rollout_with_a_timeout_and_a_termination() {
        // One env, four steps, γ = 0.5, λ = 0.5 (round numbers to compute by hand).
        // Step 1 ends by time-out, step 3 by termination; V(s_4) is never used.
        // r = [1, 1, 1, 1], V = [2, 4, 2, 4], bootstrap 10.
        //
        // t = 3 (terminal):  δ = 1 − 4 = −3;                    A₃ = −3
        // t = 2:             δ = 1 + 0.5·4 − 2 = 1;             A₂ = 1 + 0.25·(−3) = 0.25
        // t = 1 (time-out):  r = 1 + 0.5·V(s₁) = 3; done, so
        //                    δ = 3 − 4 = −1;                    A₁ = −1
        // t = 0:             δ = 1 + 0.5·4 − 2 = 1;             A₀ = 1 + 0.25·(−1) = 0.75
        let shape = RolloutShape {
            num_envs: 1,
            num_steps: 4,
        };
        let mut advantages = [0.0; 4];
        let mut returns = [0.0; 4];
        compute_gae(
            shape,
            &[1.0; 4],
            &[2.0, 4.0, 2.0, 4.0],
            &[10.0],
            &[false, true, false, true],
            &[false, true, false, false],
            0.5,
            0.5,
            &mut advantages,
            &mut returns,
        );
        assert_eq!(advantages, [0.75, -1.0, 0.25, -3.0]);
        assert_eq!(returns, [2.75, 3.0, 2.25, 1.0]);
    }

    #[test]
    fn bootstraps_the_last_step_and_keeps_envs_apart() {
        // Two envs interleaved step-major; env 1 has no dones and uses its bootstrap value.
        // Env 1: r = [0, 0], V = [0, 0], V(s₂) = 4, γ = 0.5, λ = 1:
        //   A₁ = 0.5·4 = 2, A₀ = 0 + 0.5·A₁ = 1.
        let shape = RolloutShape {
            num_envs: 2,
            num_steps: 2,
        };
        let mut advantages = [0.0; 4];
        let mut returns = [0.0; 4];
        compute_gae(
            shape,
            &[1.0, 0.0, 1.0, 0.0],
            &[0.0; 4],
            &[100.0, 4.0],
            &[false, false, true, false],
            &[false; 4],
            0.5,
            1.0,
            &mut advantages,
            &mut returns,
        );
        // Env 0: A₁ = 1 (terminal), A₀ = 1 + 0.5·1 = 1.5.
        assert_eq!(advantages, [1.5, 1.0, 1.0, 2.0]);
    }

    #[test]
    fn normalisation_gives_zero_mean_unit_std() {
        let mut values = [1.0, 2.0, 3.0, 4.0];
        normalize_in_place(&mut values);
        assert!(values.iter().sum::<f32>().abs() < 1e-6);
        let variance: f32 = values.iter().map(|v| v * v).sum::<f32>() / 3.0;
        assert!((variance - 1.0).abs() < 1e-5);
    }
}
