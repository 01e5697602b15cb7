//! Back-propagation through the depth-image CNN of [`common::nn::CnnShape`] (the paper's DIS
//! variant, §IV-B): the head's input gradient is the last convolution's output gradient as
//! it lies in memory (`[batch, images · features]` is `[batch · images, features]`), and
//! each convolution passes its input gradient down to the one before, whose parameter
//! gradients sum over every image of every sample.

use super::{conv2d_backward, mlp_backward, BackwardScratch, ConvScratch};
use common::nn::{CnnShape, CnnWorkspace, Scalar};

/// Scratch of one CNN backward pass; grows on demand.
#[derive(Debug, Clone, Default)]
pub struct CnnScratch<T> {
    mlp: BackwardScratch<T>,
    conv: ConvScratch<T>,
    /// ∂L/∂ of the current convolution's output, then of its input.
    upstream: Vec<T>,
    below: Vec<T>,
}

/// Backward of [`CnnShape::forward`]: `output_grad` is `∂L/∂output` `[batch, out]`;
/// parameter gradients are accumulated into `parameter_grad` (the parameters' layout). The
/// input is data (depth images), so no input gradient is formed.
///
/// # Panics
/// If a slice has the wrong length or `workspace` holds another batch (a programming error).
pub fn cnn_backward<T: Scalar>(
    shape: &CnnShape,
    parameters: &[T],
    input: &[T],
    workspace: &CnnWorkspace<T>,
    output_grad: &[T],
    parameter_grad: &mut [T],
    scratch: &mut CnnScratch<T>,
) {
    assert_eq!(
        parameter_grad.len(),
        shape.parameter_count(),
        "parameter gradient length"
    );
    let batch = workspace.batch();
    assert_eq!(input.len(), batch * shape.input_dim(), "input length");
    let conv_end = shape.conv_parameter_count();
    let (conv_parameters, head_parameters) = parameters.split_at(conv_end);
    let (conv_grad, head_grad) = parameter_grad.split_at_mut(conv_end);
    let layers = shape.layers();
    let images = batch * shape.images();
    // A CnnShape has at least one convolution.
    let last = layers.len() - 1;
    scratch.upstream.clear();
    scratch
        .upstream
        .resize(images * layers[last].output_dim(), T::ZERO);
    mlp_backward(
        shape.head(),
        head_parameters,
        workspace.layer_output(last),
        workspace.head(),
        output_grad,
        head_grad,
        Some(scratch.upstream.as_mut_slice()),
        &mut scratch.mlp,
    );
    // Layer by layer from the last.
    for (l, (layer, weight_range, bias_range)) in shape.conv_parameter_ranges().enumerate().rev() {
        let (weight_grad, bias_grad) =
            conv_grad[weight_range.start..bias_range.end].split_at_mut(layer.weight_len());
        let layer_input = if l == 0 {
            input
        } else {
            workspace.layer_output(l - 1)
        };
        let input_grad = if l == 0 {
            None
        } else {
            scratch.below.clear();
            scratch.below.resize(images * layer.input_dim(), T::ZERO);
            Some(scratch.below.as_mut_slice())
        };
        conv2d_backward(
            layer,
            &conv_parameters[weight_range],
            layer_input,
            workspace.layer_output(l),
            &scratch.upstream,
            weight_grad,
            bias_grad,
            input_grad,
            images,
            &mut scratch.conv,
        );
        std::mem::swap(&mut scratch.upstream, &mut scratch.below);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::gradient_check::assert_gradient;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Two images of 5 × 7 per sample, convolutions of 2 then 3 channels (stride 1, then 2)
    /// and a head with one hidden layer: every part of the encoder's backward is reached.
    fn shape() -> CnnShape {
        CnnShape::new(2, (5, 7), (&[2, 3], &[1, 2]), &[4], 3)
    }

    /// L = Σ c ⊙ CNN(x), a linear read-out with random coefficients.
    fn loss(parameters: &[f64], input: &[f64], batch: usize, coefficients: &[f64]) -> f64 {
        let mut workspace = CnnWorkspace::default();
        let output = shape().forward(parameters, input, batch, &mut workspace);
        output.iter().zip(coefficients).map(|(y, c)| y * c).sum()
    }

    #[test]
    fn cnn_gradients_match_finite_differences() {
        let shape = shape();
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let mut parameters = vec![0.0f64; shape.parameter_count()];
        shape.initialize(&mut parameters, &mut rng);
        let batch = 3;
        let input: Vec<f64> = (0..batch * shape.input_dim())
            .map(|_| rng.random_range(0.0..1.0))
            .collect();
        let coefficients: Vec<f64> = (0..batch * shape.output_dim())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let mut workspace = CnnWorkspace::default();
        shape.forward(&parameters, &input, batch, &mut workspace);
        let mut gradient = vec![0.0; parameters.len()];
        cnn_backward(
            &shape,
            &parameters,
            &input,
            &workspace,
            &coefficients,
            &mut gradient,
            &mut CnnScratch::default(),
        );
        // Every convolution weight takes part (none is an exact zero by a missed path).
        assert!(gradient[..shape.conv_parameter_count()]
            .iter()
            .all(|g| g.abs() > 0.0));
        assert_gradient("CNN parameter", &mut parameters, &gradient, |p| {
            loss(p, &input, batch, &coefficients)
        });
    }

    /// Gradients accumulate: a second backward over the same batch doubles them.
    #[test]
    fn cnn_gradients_accumulate() {
        let shape = shape();
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let mut parameters = vec![0.0f32; shape.parameter_count()];
        shape.initialize(&mut parameters, &mut rng);
        let input: Vec<f32> = (0..shape.input_dim())
            .map(|_| rng.random_range(0.0..1.0))
            .collect();
        let mut workspace = CnnWorkspace::default();
        shape.forward(&parameters, &input, 1, &mut workspace);
        let ones = vec![1.0f32; shape.output_dim()];
        let mut scratch = CnnScratch::default();
        let mut once = vec![0.0f32; parameters.len()];
        cnn_backward(
            &shape,
            &parameters,
            &input,
            &workspace,
            &ones,
            &mut once,
            &mut scratch,
        );
        let mut twice = once.clone();
        cnn_backward(
            &shape,
            &parameters,
            &input,
            &workspace,
            &ones,
            &mut twice,
            &mut scratch,
        );
        for (a, b) in once.iter().zip(&twice) {
            assert!((2.0 * a - b).abs() <= 1e-4 * (1.0 + a.abs()), "{a} {b}");
        }
    }
}
