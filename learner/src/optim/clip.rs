//! Global gradient-norm clipping, as `torch.nn.utils.clip_grad_norm_`.

/// Scales `gradient` so that its L2 norm is at most `max_norm` (coefficient
/// `max_norm / (‖g‖ + 1e-6)` when below 1) and returns the norm before clipping.
pub fn clip_gradient_norm(gradient: &mut [f32], max_norm: f32) -> f32 {
    let norm = gradient
        .iter()
        .map(|&g| f64::from(g) * f64::from(g))
        .sum::<f64>()
        .sqrt() as f32;
    let coefficient = max_norm / (norm + 1e-6);
    if coefficient < 1.0 {
        gradient.iter_mut().for_each(|g| *g *= coefficient);
    }
    norm
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clips_long_gradients_and_leaves_short_ones() {
        let mut long = vec![3.0_f32, 4.0];
        assert_eq!(clip_gradient_norm(&mut long, 1.0), 5.0);
        assert!((long[0] - 0.6).abs() < 1e-5 && (long[1] - 0.8).abs() < 1e-5);
        let mut short = vec![0.3_f32, 0.4];
        assert!((clip_gradient_norm(&mut short, 1.0) - 0.5).abs() < 1e-6);
        assert_eq!(short, vec![0.3, 0.4]);
    }
}
