//! Back-propagation through the 2-D convolution with ELU of [`common::nn::conv2d_forward`]
//! (the layers of the DIS variant's depth-image CNN, §IV-B, issue 18).
//!
//! The forward pass runs as one GEMM over the batch (im2col, [`Conv2dShape::unroll`]);
//! backward: `∂L/∂W = G · colsᵀ`, `∂L/∂b = Σ G`, and `∂L/∂x` scatters `Wᵀ · G` back over the
//! receptive fields (col2im).

use common::nn::matrix::{gemm, row_major, row_major_mut};
use common::nn::{elu_derivative_from_output, Conv2dShape, Scalar};

/// Buffers of a convolution's backward pass (the unrolled fields, the gradient before ELU
/// laid out like the forward GEMM's output, and the fields' gradients); grows on demand.
#[derive(Debug, Clone, Default)]
pub struct ConvScratch<T> {
    columns: Vec<T>,
    channel_major: Vec<T>,
    column_grad: Vec<T>,
}

/// One convolution layer backward after [`common::nn::conv2d_forward`] wrote `output` from `input`:
/// `output_grad` is `∂L/∂output` (after ELU); accumulates `∂L/∂W` and `∂L/∂b` and, when
/// `input_grad` is given, writes `∂L/∂input` (replacing its contents). It unrolls `input`
/// again rather than keep the forward's fields, so one scratch serves every layer of a stack.
///
/// # Panics
/// If a slice has the wrong length (a programming error).
#[allow(clippy::too_many_arguments)]
pub fn conv2d_backward<T: Scalar>(
    shape: &Conv2dShape,
    weight: &[T],
    input: &[T],
    output: &[T],
    output_grad: &[T],
    weight_grad: &mut [T],
    bias_grad: &mut [T],
    input_grad: Option<&mut [T]>,
    batch: usize,
    scratch: &mut ConvScratch<T>,
) {
    assert_eq!(output.len(), batch * shape.output_dim(), "output length");
    assert_eq!(output_grad.len(), output.len(), "output gradient length");
    assert_eq!(
        weight_grad.len(),
        shape.weight_len(),
        "weight gradient length"
    );
    assert_eq!(bias_grad.len(), shape.out_channels, "bias gradient length");
    // G before ELU, laid out [out_channels, batch · positions] like the forward GEMM's output.
    let positions = shape.positions();
    let total = batch * positions;
    scratch.channel_major.clear();
    scratch
        .channel_major
        .resize(shape.out_channels * total, T::ZERO);
    for sample in 0..batch {
        for channel in 0..shape.out_channels {
            let start = sample * shape.output_dim() + channel * positions;
            let target = &mut scratch.channel_major[channel * total + sample * positions..];
            for position in 0..positions {
                target[position] = output_grad[start + position]
                    * elu_derivative_from_output(output[start + position]);
            }
        }
    }
    for (b, row) in bias_grad
        .iter_mut()
        .zip(scratch.channel_major.chunks_exact(total))
    {
        for &g in row {
            *b += g;
        }
    }
    shape.unroll(input, batch, &mut scratch.columns);
    gemm(
        row_major_mut(weight_grad, shape.out_channels, shape.field_len()),
        row_major(&scratch.channel_major, shape.out_channels, total),
        row_major(&scratch.columns, shape.field_len(), total).transpose(),
        true,
    );
    if let Some(input_grad) = input_grad {
        assert_eq!(
            input_grad.len(),
            batch * shape.input_dim(),
            "input gradient length"
        );
        scratch.column_grad.clear();
        scratch
            .column_grad
            .resize(shape.field_len() * total, T::ZERO);
        gemm(
            row_major_mut(&mut scratch.column_grad, shape.field_len(), total),
            row_major(weight, shape.out_channels, shape.field_len()).transpose(),
            row_major(&scratch.channel_major, shape.out_channels, total),
            false,
        );
        input_grad.fill(T::ZERO);
        let column_grad = &scratch.column_grad;
        for (sample, image_grad) in input_grad.chunks_exact_mut(shape.input_dim()).enumerate() {
            let offset = sample * positions;
            shape.for_each_receptive_entry(|field, position, index| {
                image_grad[index] += column_grad[field * total + offset + position];
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::gradient_check::assert_gradient;
    use common::nn::{conv2d_forward, ConvWorkspace};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Two layers (stride 2, then stride 1, two channels in between), so that the first
    /// layer's gradients pass through the second's input gradient.
    fn shapes() -> [Conv2dShape; 2] {
        let first = Conv2dShape {
            in_channels: 1,
            out_channels: 2,
            height: 7,
            width: 9,
            kernel: 3,
            stride: 2,
        };
        let second = Conv2dShape {
            in_channels: 2,
            out_channels: 3,
            height: first.out_height(),
            width: first.out_width(),
            kernel: 2,
            stride: 1,
        };
        [first, second]
    }

    fn parameter_ranges(shapes: &[Conv2dShape; 2]) -> [(usize, usize, usize); 2] {
        let w0 = 0;
        let b0 = w0 + shapes[0].weight_len();
        let w1 = b0 + shapes[0].out_channels;
        let b1 = w1 + shapes[1].weight_len();
        [
            (w0, b0, shapes[0].out_channels),
            (w1, b1, shapes[1].out_channels),
        ]
    }

    fn forward(parameters: &[f64], input: &[f64], batch: usize) -> (Vec<f64>, Vec<f64>) {
        let shapes = shapes();
        let ranges = parameter_ranges(&shapes);
        let mut scratch = ConvWorkspace::default();
        let mut outputs: Vec<Vec<f64>> = Vec::new();
        for (shape, (w, b, c)) in shapes.iter().zip(ranges) {
            let mut output = vec![0.0; batch * shape.output_dim()];
            let layer_input = outputs.last().map_or(input, Vec::as_slice);
            conv2d_forward(
                shape,
                &parameters[w..b],
                &parameters[b..b + c],
                layer_input,
                &mut output,
                batch,
                &mut scratch,
            );
            outputs.push(output);
        }
        let output = outputs.pop().expect("two layers");
        (outputs.pop().expect("two layers"), output)
    }

    #[test]
    fn stacked_convolution_gradients_match_finite_differences() {
        let shapes = shapes();
        assert_eq!((shapes[0].out_height(), shapes[0].out_width()), (3, 4));
        let ranges = parameter_ranges(&shapes);
        let count = ranges[1].1 + shapes[1].out_channels;
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let mut parameters: Vec<f64> = (0..count).map(|_| rng.random_range(-0.6..0.6)).collect();
        let batch = 2;
        let input: Vec<f64> = (0..batch * shapes[0].input_dim())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let coefficients: Vec<f64> = (0..batch * shapes[1].output_dim())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let loss = |parameters: &[f64], input: &[f64]| -> f64 {
            let (_, output) = forward(parameters, input, batch);
            output.iter().zip(&coefficients).map(|(y, c)| y * c).sum()
        };

        // Backward from the read-out down: layer l reads activations[l], wrote
        // activations[l + 1]; its input gradient is the next layer down's upstream gradient.
        let (hidden, output) = forward(&parameters, &input, batch);
        let activations = [input.clone(), hidden, output];
        let mut gradient = vec![0.0; count];
        let mut upstream = coefficients.clone();
        let mut scratch = ConvScratch::default();
        for layer in (0..shapes.len()).rev() {
            let (w, b, c) = ranges[layer];
            let (weight_grad, bias_grad) = gradient[w..b + c].split_at_mut(b - w);
            let mut below = vec![0.0; activations[layer].len()];
            conv2d_backward(
                &shapes[layer],
                &parameters[w..b],
                &activations[layer],
                &activations[layer + 1],
                &upstream,
                weight_grad,
                bias_grad,
                Some(&mut below),
                batch,
                &mut scratch,
            );
            upstream = below;
        }
        let input_grad = upstream;

        let mut perturbed = input.clone();
        assert_gradient("input", &mut perturbed, &input_grad, |x| {
            loss(&parameters, x)
        });
        assert_gradient("parameter", &mut parameters, &gradient, |p| loss(p, &input));
        // The stride skips no pixel's gradient by accident: with a 3-kernel at stride 2 over 9
        // columns every input pixel lies in some receptive field.
        assert!(input_grad.iter().all(|g| g.abs() > 0.0));
    }
}
