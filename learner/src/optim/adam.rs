//! Adam (Kingma & Ba 2015) with bias correction, as `torch.optim.Adam` with default betas.
//!
//! `m ← β₁ m + (1 − β₁) g`, `v ← β₂ v + (1 − β₂) g²`,
//! `θ ← θ − lr · (m / (1 − β₁ᵗ)) / (√(v / (1 − β₂ᵗ)) + ε)`.

/// Adam hyperparameters (PyTorch's defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Adam {
    /// β₁. Default 0.9.
    pub beta1: f64,
    /// β₂. Default 0.999.
    pub beta2: f64,
    /// ε. Default 1e-8.
    pub epsilon: f64,
}

impl Default for Adam {
    fn default() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
        }
    }
}

/// Adam's per-parameter state: first and second moments and the step count.
#[derive(Debug, Clone, PartialEq)]
pub struct AdamState {
    /// First moment m (same layout as the parameters).
    pub first_moment: Vec<f32>,
    /// Second moment v.
    pub second_moment: Vec<f32>,
    /// Steps taken (t).
    pub step: u64,
}

impl AdamState {
    /// Zero state for `parameter_count` parameters.
    pub fn new(parameter_count: usize) -> Self {
        Self {
            first_moment: vec![0.0; parameter_count],
            second_moment: vec![0.0; parameter_count],
            step: 0,
        }
    }
}

impl Adam {
    /// One Adam step of `parameters` along `gradient` with `learning_rate`.
    ///
    /// # Panics
    /// If the lengths of parameters, gradient and state differ (a programming error).
    pub fn step(
        &self,
        learning_rate: f64,
        parameters: &mut [f32],
        gradient: &[f32],
        state: &mut AdamState,
    ) {
        assert!(parameters.len() == gradient.len() && gradient.len() == state.first_moment.len());
        state.step += 1;
        let t = state.step as i32;
        let bias1 = 1.0 - self.beta1.powi(t);
        let bias2 = 1.0 - self.beta2.powi(t);
        let step_size = (learning_rate / bias1) as f32;
        let inverse_sqrt_bias2 = (1.0 / bias2.sqrt()) as f32;
        let (beta1, beta2, epsilon) = (self.beta1 as f32, self.beta2 as f32, self.epsilon as f32);
        for (((p, &g), m), v) in parameters
            .iter_mut()
            .zip(gradient)
            .zip(state.first_moment.iter_mut())
            .zip(state.second_moment.iter_mut())
        {
            *m = beta1 * *m + (1.0 - beta1) * g;
            *v = beta2 * *v + (1.0 - beta2) * g * g;
            *p -= step_size * *m / (v.sqrt() * inverse_sqrt_bias2 + epsilon);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_step_moves_each_parameter_by_the_learning_rate() {
        // With bias correction the first step is lr · g / (|g| + ε) ≈ lr · sign(g).
        let mut parameters = vec![1.0_f32, -2.0, 0.5];
        let mut state = AdamState::new(3);
        Adam::default().step(0.1, &mut parameters, &[3.0, -0.01, 0.0], &mut state);
        assert!((parameters[0] - 0.9).abs() < 1e-6);
        assert!((parameters[1] - -1.9).abs() < 1e-5);
        assert_eq!(parameters[2], 0.5);
        assert_eq!(state.step, 1);
    }

    #[test]
    fn minimises_a_quadratic() {
        let mut parameters = vec![3.0_f32, -4.0];
        let mut state = AdamState::new(2);
        for _ in 0..2000 {
            let gradient: Vec<f32> = parameters.iter().map(|p| 2.0 * (p - 1.0)).collect();
            Adam::default().step(0.01, &mut parameters, &gradient, &mut state);
        }
        assert!(
            parameters.iter().all(|p| (p - 1.0).abs() < 1e-3),
            "{parameters:?}"
        );
    }
}
