//! 2-D convolution with ELU: the layers of the small CNN over depth images in the paper's DIS
//! variant (§IV-B, issue 18). The forward pass lives here, beside the MLP's, because the
//! diagnostics compute the terrain latent z_l outside the learner; the learner adds the
//! backward pass.
//!
//! A layer maps `[batch, in_channels, height, width]` to `[batch, out_channels, out_height,
//! out_width]` (each sample channel after channel, each channel row after row) with a square
//! kernel, a stride and no padding ("valid"), then adds the bias and applies ELU. It runs as
//! one GEMM over the whole batch: the receptive fields are unrolled into the columns of
//! `[in_channels · kernel², batch · positions]` (im2col), and `W [out_channels,
//! in_channels · kernel²]` multiplies them (PyTorch's `Conv2d` weight `[out, in, k, k]`,
//! row-major, is this matrix).

use super::matrix::{gemm, row_major, row_major_mut};
use super::Scalar;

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

    /// Whether the kernel fits the input and the stride is positive (what
    /// [`Self::out_height`] and [`Self::out_width`] assert).
    pub fn fits(&self) -> bool {
        self.kernel > 0
            && self.kernel <= self.height
            && self.kernel <= self.width
            && self.stride > 0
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

    /// Weight and bias entries.
    pub fn parameter_count(&self) -> usize {
        self.weight_len() + self.out_channels
    }

    /// Multiply-accumulates of one sample's forward pass.
    pub fn forward_macs(&self) -> usize {
        self.weight_len() * self.positions()
    }

    /// For each entry of a receptive field (channel, then kernel row, then kernel column: the
    /// weight row's order) and each output position (row after row), the input index it
    /// reads within one sample: `visit(field, position, input_index)`. im2col and its
    /// inverse both walk this.
    pub fn for_each_receptive_entry(&self, mut visit: impl FnMut(usize, usize, usize)) {
        let (out_height, out_width) = (self.out_height(), self.out_width());
        let mut field = 0;
        for channel in 0..self.in_channels {
            for dy in 0..self.kernel {
                for dx in 0..self.kernel {
                    for row in 0..out_height {
                        let y = row * self.stride + dy;
                        let start = (channel * self.height + y) * self.width + dx;
                        for column in 0..out_width {
                            visit(
                                field,
                                row * out_width + column,
                                start + column * self.stride,
                            );
                        }
                    }
                    field += 1;
                }
            }
        }
    }

    /// Unrolls the receptive fields of `input [batch, input_dim]` into `columns
    /// [field_len, batch · positions]` (im2col), resizing it.
    ///
    /// # Panics
    /// If `input` has the wrong length (a programming error).
    pub fn unroll<T: Scalar>(&self, input: &[T], batch: usize, columns: &mut Vec<T>) {
        assert_eq!(input.len(), batch * self.input_dim(), "input length");
        let positions = self.positions();
        let stride = batch * positions;
        columns.clear();
        columns.resize(self.field_len() * stride, T::ZERO);
        for (sample, image) in input.chunks_exact(self.input_dim()).enumerate() {
            let offset = sample * positions;
            self.for_each_receptive_entry(|field, position, index| {
                columns[field * stride + offset + position] = image[index];
            });
        }
    }
}

/// Buffers of a convolution's forward pass: the unrolled fields and the GEMM output before
/// it is laid out per sample. Grows on demand.
#[derive(Debug, Clone, Default)]
pub struct ConvWorkspace<T> {
    columns: Vec<T>,
    channel_major: Vec<T>,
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
    workspace: &mut ConvWorkspace<T>,
) {
    assert_eq!(weight.len(), shape.weight_len(), "weight length");
    assert_eq!(bias.len(), shape.out_channels, "bias length");
    assert_eq!(output.len(), batch * shape.output_dim(), "output length");
    shape.unroll(input, batch, &mut workspace.columns);
    let positions = shape.positions();
    let total = batch * positions;
    workspace.channel_major.clear();
    workspace
        .channel_major
        .resize(shape.out_channels * total, T::ZERO);
    gemm(
        row_major_mut(&mut workspace.channel_major, shape.out_channels, total),
        row_major(weight, shape.out_channels, shape.field_len()),
        row_major(&workspace.columns, shape.field_len(), total),
        false,
    );
    for (channel, (row, &b)) in workspace
        .channel_major
        .chunks_exact(total)
        .zip(bias)
        .enumerate()
    {
        for (sample, values) in row.chunks_exact(positions).enumerate() {
            let start = sample * shape.output_dim() + channel * positions;
            for (out, &value) in output[start..start + positions].iter_mut().zip(values) {
                *out = (value + b).elu();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
            &mut ConvWorkspace::default(),
        );
        assert_eq!(output, vec![8.5, 12.5, 20.5, 24.5]);
    }

    /// The unrolled fields against the definition, at a stride, two channels and two
    /// samples: entry (channel, dy, dx) of the field at output (row, column) of sample s is
    /// pixel (channel, row · stride + dy, column · stride + dx) of s.
    #[test]
    fn im2col_reads_each_field_where_the_definition_says() {
        let shape = Conv2dShape {
            in_channels: 2,
            out_channels: 1,
            height: 5,
            width: 7,
            kernel: 3,
            stride: 2,
        };
        assert_eq!((shape.out_height(), shape.out_width()), (2, 3));
        let batch = 2;
        let input: Vec<f64> = (0..batch * shape.input_dim()).map(|v| v as f64).collect();
        let mut columns = Vec::new();
        shape.unroll(&input, batch, &mut columns);
        let total = batch * shape.positions();
        for sample in 0..batch {
            for channel in 0..2 {
                for dy in 0..3 {
                    for dx in 0..3 {
                        let field = (channel * 3 + dy) * 3 + dx;
                        for row in 0..2 {
                            for column in 0..3 {
                                let pixel = sample * shape.input_dim()
                                    + (channel * 5 + row * 2 + dy) * 7
                                    + column * 2
                                    + dx;
                                let position = sample * shape.positions() + row * 3 + column;
                                assert_eq!(columns[field * total + position], input[pixel]);
                            }
                        }
                    }
                }
            }
        }
    }
}
