//! Backward pass of a dense layer, of ELU, and of a whole MLP.
//!
//! For a layer `Y = X Wᵀ + b` (`X [n, in]`, `W [out, in]`, `Y [n, out]`) with upstream
//! gradient `G = ∂L/∂Y`:
//! - `∂L/∂W = Gᵀ X` (`[out, in]`), `∂L/∂b = Σ_rows G`, `∂L/∂X = G W`.
//!
//! For ELU, `∂y/∂x = 1` for `y > 0` and `y + 1` otherwise, taken from the cached output.

use common::nn::matrix::{gemm, row_major, row_major_mut};
use common::nn::{elu_derivative_from_output, MlpShape, MlpWorkspace, Scalar};

/// Scratch of one backward pass: two `[batch, max width]` gradient buffers used in turn.
#[derive(Debug, Clone, Default)]
pub struct BackwardScratch<T> {
    current: Vec<T>,
    next: Vec<T>,
}

impl<T: Scalar> BackwardScratch<T> {
    /// Scratch for batches up to `batch` through networks no wider than `max_width`.
    pub fn new(batch: usize, max_width: usize) -> Self {
        Self {
            current: vec![T::ZERO; batch * max_width],
            next: vec![T::ZERO; batch * max_width],
        }
    }

    fn prepare(&mut self, len: usize) {
        if self.current.len() < len {
            self.current.resize(len, T::ZERO);
            self.next.resize(len, T::ZERO);
        }
    }
}

/// Backward of one dense layer: accumulates `∂L/∂W += Gᵀ X` and `∂L/∂b += Σ G` and, when
/// `input_grad` is given, writes `∂L/∂X = G W` (replacing its contents).
///
/// # Panics
/// If a slice has the wrong length (a programming error).
#[allow(clippy::too_many_arguments)]
pub fn dense_backward<T: Scalar>(
    weight: &[T],
    input: &[T],
    output_grad: &[T],
    weight_grad: &mut [T],
    bias_grad: &mut [T],
    input_grad: Option<&mut [T]>,
    batch: usize,
    input_dim: usize,
    output_dim: usize,
) {
    gemm(
        row_major_mut(weight_grad, output_dim, input_dim),
        row_major(output_grad, batch, output_dim).transpose(),
        row_major(input, batch, input_dim),
        true,
    );
    for row in output_grad.chunks_exact(output_dim) {
        for (b, &g) in bias_grad.iter_mut().zip(row) {
            *b += g;
        }
    }
    if let Some(input_grad) = input_grad {
        gemm(
            row_major_mut(input_grad, batch, input_dim),
            row_major(output_grad, batch, output_dim),
            row_major(weight, output_dim, input_dim),
            false,
        );
    }
}

/// Backward of a whole MLP after [`MlpShape::forward`] filled `workspace` with `input`.
///
/// `output_grad` is `∂L/∂output` `[batch, out]`; parameter gradients are accumulated into
/// `parameter_grad` (same flat layout as the parameters); `∂L/∂input` is written to
/// `input_grad` when given (skip it for networks whose input is data).
///
/// # Panics
/// If a slice has the wrong length or `workspace` holds another batch size (a programming
/// error).
#[allow(clippy::too_many_arguments)]
pub fn mlp_backward<T: Scalar>(
    shape: &MlpShape,
    parameters: &[T],
    input: &[T],
    workspace: &MlpWorkspace<T>,
    output_grad: &[T],
    parameter_grad: &mut [T],
    input_grad: Option<&mut [T]>,
    scratch: &mut BackwardScratch<T>,
) {
    let batch = workspace.batch();
    assert_eq!(
        output_grad.len(),
        batch * shape.output_dim(),
        "output gradient length"
    );
    assert_eq!(
        parameter_grad.len(),
        shape.parameter_count(),
        "parameter gradient length"
    );
    scratch.prepare(batch * shape.max_width());
    let layers = shape.num_layers();
    scratch.current[..output_grad.len()].copy_from_slice(output_grad);
    let mut input_grad = input_grad;
    for layer in (0..layers).rev() {
        let (input_dim, output_dim) = shape.layer_dims(layer);
        let grad_len = batch * output_dim;
        if layer + 1 < layers {
            let output = workspace.layer_output(layer, output_dim);
            for (g, &y) in scratch.current[..grad_len].iter_mut().zip(output) {
                *g *= elu_derivative_from_output(y);
            }
        }
        let layer_input: &[T] = if layer == 0 {
            input
        } else {
            workspace.layer_output(layer - 1, input_dim)
        };
        let (weight_grad, bias_grad) = split_layer_grad(shape, parameter_grad, layer);
        let weight = &parameters[shape.weight_range(layer)];
        let BackwardScratch { current, next } = &mut *scratch;
        let propagate: Option<&mut [T]> = if layer > 0 {
            Some(&mut next[..batch * input_dim])
        } else {
            input_grad.as_deref_mut()
        };
        dense_backward(
            weight,
            layer_input,
            &current[..grad_len],
            weight_grad,
            bias_grad,
            propagate,
            batch,
            input_dim,
            output_dim,
        );
        if layer > 0 {
            std::mem::swap(&mut scratch.current, &mut scratch.next);
        }
    }
}

fn split_layer_grad<'g, T>(
    shape: &MlpShape,
    parameter_grad: &'g mut [T],
    layer: usize,
) -> (&'g mut [T], &'g mut [T]) {
    let weight = shape.weight_range(layer);
    let bias = shape.bias_range(layer);
    let (weight_grad, rest) = parameter_grad[weight.start..bias.end].split_at_mut(weight.len());
    (weight_grad, rest)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::gradient_check::assert_gradient;
    use common::nn::Mlp;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// L = Σ c ⊙ MLP(x), a linear read-out with random coefficients so every output matters.
    fn loss(
        shape: &MlpShape,
        parameters: &[f64],
        input: &[f64],
        batch: usize,
        coefficients: &[f64],
    ) -> f64 {
        let mut workspace = MlpWorkspace::new(shape, batch);
        let output = shape.forward(parameters, input, batch, &mut workspace);
        output.iter().zip(coefficients).map(|(y, c)| y * c).sum()
    }

    fn check_mlp(hidden: &[usize], seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let shape = MlpShape::new(5, hidden, 3);
        let mlp: Mlp<f64> = Mlp::new(shape.clone(), &mut rng);
        let batch = 4;
        let input: Vec<f64> = (0..batch * 5)
            .map(|_| rng.random_range(-2.0..2.0))
            .collect();
        let coefficients: Vec<f64> = (0..batch * 3)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let mut workspace = MlpWorkspace::new(&shape, batch);
        mlp.forward(&input, batch, &mut workspace);
        let mut parameter_grad = vec![0.0; shape.parameter_count()];
        let mut input_grad = vec![0.0; batch * 5];
        let mut scratch = BackwardScratch::new(batch, shape.max_width());
        mlp_backward(
            &shape,
            mlp.parameters(),
            &input,
            &workspace,
            &coefficients,
            &mut parameter_grad,
            Some(&mut input_grad),
            &mut scratch,
        );
        let mut parameters = mlp.parameters().to_vec();
        assert_gradient("parameter", &mut parameters, &parameter_grad, |p| {
            loss(&shape, p, &input, batch, &coefficients)
        });
        let mut perturbed = input.clone();
        assert_gradient("input", &mut perturbed, &input_grad, |x| {
            loss(&shape, mlp.parameters(), x, batch, &coefficients)
        });
    }

    #[test]
    fn dense_layer_gradient_matches_finite_differences() {
        check_mlp(&[], 1);
    }

    #[test]
    fn elu_mlp_gradients_match_finite_differences() {
        check_mlp(&[7], 2);
        check_mlp(&[6, 4, 5], 3);
    }

    #[test]
    fn parameter_gradients_accumulate() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let shape = MlpShape::new(3, &[4], 2);
        let mlp: Mlp<f64> = Mlp::new(shape.clone(), &mut rng);
        let input = vec![0.3, -0.2, 0.9];
        let mut workspace = MlpWorkspace::new(&shape, 1);
        mlp.forward(&input, 1, &mut workspace);
        let mut scratch = BackwardScratch::new(1, 4);
        let mut once = vec![0.0; shape.parameter_count()];
        mlp_backward(
            &shape,
            mlp.parameters(),
            &input,
            &workspace,
            &[1.0, 2.0],
            &mut once,
            None,
            &mut scratch,
        );
        let mut twice = once.clone();
        mlp_backward(
            &shape,
            mlp.parameters(),
            &input,
            &workspace,
            &[1.0, 2.0],
            &mut twice,
            None,
            &mut scratch,
        );
        for (a, b) in once.iter().zip(&twice) {
            assert!((2.0 * a - b).abs() < 1e-12);
        }
    }
}
