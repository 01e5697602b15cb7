//! 2-D convolution with ELU: the layers of the small CNN over depth images in the paper's DIS
//! variant (§IV-B, issue 18).
//!
//! A layer maps `[batch, in_channels, height, width]` to `[batch, out_channels, out_height,
//! out_width]` (each sample channel after channel, each channel row after row) with a square
//! kernel, a stride and no padding ("valid"), then adds the bias and applies ELU. It runs as
//! one GEMM over the whole batch: the receptive fields are unrolled into the columns of
//! `[in_channels · kernel², batch · positions]` (im2col), and `W [out_channels,
//! in_channels · kernel²]` multiplies them. Backward: `∂L/∂W = G · colsᵀ`, `∂L/∂b = Σ G`, and
//! `∂L/∂x` scatters `Wᵀ · G` back over the receptive fields (col2im).

use common::nn::matrix::{gemm, row_major, row_major_mut};
use common::nn::{elu_derivative_from_output, Scalar};

/// The widths of one convolution layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Conv2dShape {
    /// Input channels (1 for a depth image).
    pub in_channels: usize,
    /// Output channels (filters).
    pub out_channels: usize,
    /// Input height (pixels).
    pub height: usize,
    /// Input width (pixels).
    pub width: usize,
    /// Kernel side (pixels).
    pub kernel: usize,
    /// Step between receptive fields (pixels).
    pub stride: usize,
}

impl Conv2dShape {
    /// Output height: `(height − kernel) / stride + 1`.
    ///
    /// # Panics
    /// If the kernel is larger than the input or the stride is zero (a programming error).
    pub fn out_height(&self) -> usize {
        assert!(self.kernel <= self.height && self.stride > 0, "{self:?}");
        (self.height - self.kernel) / self.stride + 1
    }

    /// Output width: `(width − kernel) / stride + 1`.
    ///
    /// # Panics
    /// If the kernel is larger than the input or the stride is zero (a programming error).
    pub fn out_width(&self) -> usize {
        assert!(self.kernel <= self.width && self.stride > 0, "{self:?}");
        (self.width - self.kernel) / self.stride + 1
    }

    /// Output positions per channel.
    pub fn positions(&self) -> usize {
        self.out_height() * self.out_width()
    }

    /// Values of one input sample.
    pub fn input_dim(&self) -> usize {
        self.in_channels * self.height * self.width
    }

    /// Values of one output sample.
    pub fn output_dim(&self) -> usize {
        self.out_channels * self.positions()
    }

    /// Length of one receptive field, the weight matrix's row: `in_channels · kernel²`.
    pub fn field_len(&self) -> usize {
        self.in_channels * self.kernel * self.kernel
    }

    /// Weight entries (`[out_channels, field_len]`, row-major); the bias has `out_channels`.
    pub fn weight_len(&self) -> usize {
        self.out_channels * self.field_len()
    }

    /// Multiply-accumulates of one sample's forward pass.
    pub fn forward_macs(&self) -> usize {
        self.weight_len() * self.positions()
    }

    /// The input index of entry `field` of the receptive field at output position
    /// `(row, column)` of one sample.
    fn input_index(&self, field: usize, row: usize, column: usize) -> usize {
        let kernel_area = self.kernel * self.kernel;
        let channel = field / kernel_area;
        let within = field % kernel_area;
        let (dy, dx) = (within / self.kernel, within % self.kernel);
        let y = row * self.stride + dy;
        let x = column * self.stride + dx;
        (channel * self.height + y) * self.width + x
    }

    /// Unrolls the receptive fields of `input [batch, input_dim]` into `columns
    /// [field_len, batch · positions]` (im2col).
    fn unroll<T: Scalar>(&self, input: &[T], batch: usize, columns: &mut Vec<T>) {
        let (positions, out_width) = (self.positions(), self.out_width());
        let stride = batch * positions;
        columns.clear();
        columns.resize(self.field_len() * stride, T::ZERO);
        for (sample, image) in input.chunks_exact(self.input_dim()).enumerate() {
            for field in 0..self.field_len() {
                let start = field * stride + sample * positions;
                let row_of_columns = &mut columns[start..start + positions];
                for (position, value) in row_of_columns.iter_mut().enumerate() {
                    let index = self.input_index(field, position / out_width, position % out_width);
                    *value = image[index];
                }
            }
        }
    }
}

/// Buffers of a convolution's forward and backward passes (the unrolled fields and the GEMM
/// outputs before they are laid out per sample); grows on demand.
#[derive(Debug, Clone, Default)]
pub struct ConvScratch<T> {
    columns: Vec<T>,
    channel_major: Vec<T>,
    column_grad: Vec<T>,
}

impl<T: Scalar> ConvScratch<T> {
    /// Zeroes the `[out_channels, batch · positions]` GEMM output; returns `(positions,
    /// batch · positions)`.
    fn clear_channel_major(&mut self, shape: &Conv2dShape, batch: usize) -> (usize, usize) {
        let positions = shape.positions();
        let total = batch * positions;
        self.channel_major.clear();
        self.channel_major
            .resize(shape.out_channels * total, T::ZERO);
        (positions, total)
    }
}

/// One convolution layer forward: `output [batch, output_dim] = ELU(W ⋆ input + b)`.
///
/// # Panics
/// If a slice has the wrong length (a programming error).
pub fn conv2d_forward<T: Scalar>(
    shape: &Conv2dShape,
    weight: &[T],
    bias: &[T],
    input: &[T],
    output: &mut [T],
    batch: usize,
    scratch: &mut ConvScratch<T>,
) {
    assert_eq!(weight.len(), shape.weight_len(), "weight length");
    assert_eq!(bias.len(), shape.out_channels, "bias length");
    assert_eq!(input.len(), batch * shape.input_dim(), "input length");
    assert_eq!(output.len(), batch * shape.output_dim(), "output length");
    shape.unroll(input, batch, &mut scratch.columns);
    let (positions, total) = scratch.clear_channel_major(shape, batch);
    gemm(
        row_major_mut(&mut scratch.channel_major, shape.out_channels, total),
        row_major(weight, shape.out_channels, shape.field_len()),
        row_major(&scratch.columns, shape.field_len(), total),
        false,
    );
    for (channel, (row, &b)) in scratch
        .channel_major
        .chunks_exact(total)
        .zip(bias)
        .enumerate()
    {
        for (sample, values) in row.chunks_exact(positions).enumerate() {
            let start = sample * shape.output_dim() + channel * positions;
            for (out, &value) in output[start..start + positions].iter_mut().zip(values) {
                *out = common::nn::elu(value + b);
            }
        }
    }
}

/// One convolution layer backward after [`conv2d_forward`] wrote `output` from `input`:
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
    let (positions, total) = scratch.clear_channel_major(shape, batch);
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
        let out_width = shape.out_width();
        for (sample, image_grad) in input_grad.chunks_exact_mut(shape.input_dim()).enumerate() {
            for field in 0..shape.field_len() {
                let start = field * total + sample * positions;
                let row = &scratch.column_grad[start..start + positions];
                for (position, &gradient) in row.iter().enumerate() {
                    let index =
                        shape.input_index(field, position / out_width, position % out_width);
                    image_grad[index] += gradient;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::gradient_check::assert_gradient;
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
        let mut scratch = ConvScratch::default();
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

    #[test]
    fn a_convolution_is_the_sum_over_its_receptive_field() {
        // One 2 × 2 filter of ones over a 3 × 3 ramp, stride 1: each output is the sum of its
        // four pixels, through ELU (all positive here, so ELU is the identity).
        let shape = Conv2dShape {
            in_channels: 1,
            out_channels: 1,
            height: 3,
            width: 3,
            kernel: 2,
            stride: 1,
        };
        let image: Vec<f32> = (0..9).map(|v| v as f32).collect();
        let mut output = vec![0.0; 4];
        conv2d_forward(
            &shape,
            &[1.0; 4],
            &[0.5],
            &image,
            &mut output,
            1,
            &mut ConvScratch::default(),
        );
        assert_eq!(output, vec![8.5, 12.5, 20.5, 24.5]);
    }
}
