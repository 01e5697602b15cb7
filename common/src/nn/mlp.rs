//! Dense layers with ELU, stacked into multilayer perceptrons.
//!
//! A [`MlpShape`] is the list of widths `[in, hidden…, out]`; its parameters live in one flat
//! slice, layer by layer, each layer its PyTorch `nn.Linear` weight `[out, in]` (row-major)
//! then its bias `[out]`. Between layers sits ELU; the output layer is linear — the
//! `nn.Sequential(Linear, ELU, Linear, ELU, …, Linear)` stacks of rsl_rl.
//!
//! # Shapes
//! Inputs and outputs are row-major `[batch, features]`.

use super::matrix::{gemm, row_major, row_major_mut};
use super::Scalar;
use rand::Rng;
use std::ops::Range;

/// ELU(x) = x for x > 0, eˣ − 1 otherwise (α = 1, PyTorch's default).
#[inline]
pub fn elu<T: Scalar>(x: T) -> T {
    x.elu()
}

/// dELU/dx written in terms of the output y = ELU(x): 1 for y > 0, y + 1 otherwise.
#[inline]
pub fn elu_derivative_from_output<T: Scalar>(y: T) -> T {
    if y > T::ZERO {
        T::ONE
    } else {
        y + T::ONE
    }
}

/// The widths of an MLP, `[in, hidden…, out]` (at least two entries).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MlpShape {
    widths: Vec<usize>,
}

impl MlpShape {
    /// `input → hidden… → output`.
    pub fn new(input_dim: usize, hidden: &[usize], output_dim: usize) -> Self {
        let mut widths = Vec::with_capacity(hidden.len() + 2);
        widths.push(input_dim);
        widths.extend_from_slice(hidden);
        widths.push(output_dim);
        Self { widths }
    }

    /// All widths, input first.
    pub fn widths(&self) -> &[usize] {
        &self.widths
    }

    /// Hidden widths only.
    pub fn hidden(&self) -> &[usize] {
        &self.widths[1..self.widths.len() - 1]
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.widths[0]
    }

    /// Output width.
    pub fn output_dim(&self) -> usize {
        self.widths[self.widths.len() - 1]
    }

    /// Number of dense layers.
    pub fn num_layers(&self) -> usize {
        self.widths.len() - 1
    }

    /// Widest layer output (scratch sizing).
    pub fn max_width(&self) -> usize {
        self.widths.iter().copied().max().unwrap_or(0)
    }

    /// `(in, out)` of dense layer `layer`.
    pub fn layer_dims(&self, layer: usize) -> (usize, usize) {
        (self.widths[layer], self.widths[layer + 1])
    }

    /// Offset of layer `layer`'s weight inside the flat parameter slice.
    fn layer_offset(&self, layer: usize) -> usize {
        (0..layer)
            .map(|l| self.widths[l + 1] * (self.widths[l] + 1))
            .sum()
    }

    /// Range of layer `layer`'s weight `[out, in]` in the flat parameters.
    pub fn weight_range(&self, layer: usize) -> Range<usize> {
        let (input, output) = self.layer_dims(layer);
        let start = self.layer_offset(layer);
        start..start + output * input
    }

    /// Range of layer `layer`'s bias `[out]` in the flat parameters.
    pub fn bias_range(&self, layer: usize) -> Range<usize> {
        let (_, output) = self.layer_dims(layer);
        let start = self.weight_range(layer).end;
        start..start + output
    }

    /// Number of parameters (weights and biases of all layers).
    pub fn parameter_count(&self) -> usize {
        self.layer_offset(self.num_layers())
    }

    /// Index of dense layer `layer` inside the PyTorch `nn.Sequential` (ELUs occupy the odd
    /// indices): `2 × layer`.
    pub fn sequential_index(layer: usize) -> usize {
        2 * layer
    }

    /// Multiply-accumulates of one sample's forward pass.
    pub fn forward_macs(&self) -> usize {
        (0..self.num_layers())
            .map(|l| self.widths[l] * self.widths[l + 1])
            .sum()
    }

    /// Fills `parameters` with PyTorch's default `nn.Linear` initialisation (weight and bias
    /// uniform in ±1/√in), as rsl_rl uses it; a layer without inputs gets a zero bias, as
    /// PyTorch gives it (bound 0 for fan-in 0).
    ///
    /// # Panics
    /// If `parameters` is not [`MlpShape::parameter_count`] long.
    pub fn initialize<T: Scalar, R: Rng + ?Sized>(&self, parameters: &mut [T], rng: &mut R) {
        assert_eq!(parameters.len(), self.parameter_count());
        for layer in 0..self.num_layers() {
            let (input, _) = self.layer_dims(layer);
            let range = self.weight_range(layer).start..self.bias_range(layer).end;
            if input == 0 {
                parameters[range].fill(T::ZERO);
                continue;
            }
            let bound = 1.0 / (input as f64).sqrt();
            for value in &mut parameters[range] {
                *value = T::from_f64(rng.random_range(-bound..bound));
            }
        }
    }

    /// Batched forward pass into `workspace`, which keeps every layer's output (ELU applied
    /// on hidden layers) for a backward pass; returns the output `[batch, out]`.
    ///
    /// Allocates nothing once `workspace` has seen a batch this large.
    ///
    /// # Panics
    /// If `parameters` or `input` have the wrong length (a programming error).
    pub fn forward<'w, T: Scalar>(
        &self,
        parameters: &[T],
        input: &[T],
        batch: usize,
        workspace: &'w mut MlpWorkspace<T>,
    ) -> &'w [T] {
        assert_eq!(
            parameters.len(),
            self.parameter_count(),
            "parameter slice length"
        );
        assert_eq!(input.len(), batch * self.input_dim(), "input length");
        workspace.prepare(self, batch);
        let last = self.num_layers() - 1;
        for layer in 0..self.num_layers() {
            let (input_dim, output_dim) = self.layer_dims(layer);
            let (before, rest) = workspace.outputs.split_at_mut(layer);
            let layer_input: &[T] = if layer == 0 {
                input
            } else {
                &before[layer - 1][..batch * input_dim]
            };
            let output = &mut rest[0][..batch * output_dim];
            dense_forward(
                &parameters[self.weight_range(layer)],
                &parameters[self.bias_range(layer)],
                layer_input,
                output,
                batch,
                input_dim,
                output_dim,
                layer != last,
            );
        }
        workspace.batch = batch;
        &workspace.outputs[last][..batch * self.output_dim()]
    }
}

/// One dense layer: `output[batch, out] = input[batch, in] · weightᵀ + bias`, then ELU when
/// `apply_elu`.
///
/// # Panics
/// If a slice has the wrong length (a programming error).
#[allow(clippy::too_many_arguments)]
pub fn dense_forward<T: Scalar>(
    weight: &[T],
    bias: &[T],
    input: &[T],
    output: &mut [T],
    batch: usize,
    input_dim: usize,
    output_dim: usize,
    apply_elu: bool,
) {
    assert_eq!(weight.len(), output_dim * input_dim, "weight length");
    assert_eq!(bias.len(), output_dim, "bias length");
    assert_eq!(input.len(), batch * input_dim, "input length");
    assert_eq!(output.len(), batch * output_dim, "output length");
    if output_dim == 0 {
        return;
    }
    if input_dim <= DIRECT_INPUT_DIM {
        direct_forward(weight, input, output, input_dim, output_dim);
    } else {
        gemm(
            row_major_mut(output, batch, output_dim),
            row_major(input, batch, input_dim),
            row_major(weight, output_dim, input_dim).transpose(),
            false,
        );
    }
    if apply_elu {
        T::add_bias_elu(output, bias);
    } else {
        for row in output.chunks_exact_mut(output_dim) {
            for (value, &b) in row.iter_mut().zip(bias) {
                *value += b;
            }
        }
    }
}

/// Input widths up to which [`dense_forward`] multiplies directly instead of through a
/// GEMM: a PointNet's first layer has 3 inputs per point, a depth too shallow for the GEMM's
/// register blocking to pay for its packing. These layers run in f32 (or f64) even where
/// `ppo.precision = "bf16"` asks the GEMMs for bf16 operands: more precise, and as fast.
pub const DIRECT_INPUT_DIM: usize = 4;

/// `output[batch, out] = input[batch, in] · weightᵀ` for a narrow `in`, row by row as a sum
/// of `in` scaled weight columns (vectorised across the outputs; `f32` with AVX2 + FMA
/// where the CPU has them).
fn direct_forward<T: Scalar>(
    weight: &[T],
    input: &[T],
    output: &mut [T],
    input_dim: usize,
    output_dim: usize,
) {
    if input_dim == 0 {
        output.fill(T::ZERO);
        return;
    }
    // The weight's columns, each contiguous: `columns[k · out + j] = weight[j, k]`; on the
    // stack for the widths of any PointNet preset, so that a forward pass allocates nothing.
    let mut on_stack = [T::ZERO; DIRECT_STACK_VALUES];
    let mut on_heap = Vec::new();
    let columns = if input_dim * output_dim <= DIRECT_STACK_VALUES {
        &mut on_stack[..input_dim * output_dim]
    } else {
        on_heap.resize(input_dim * output_dim, T::ZERO);
        &mut on_heap[..]
    };
    for (j, weight_row) in weight.chunks_exact(input_dim).enumerate() {
        for (k, &w) in weight_row.iter().enumerate() {
            columns[k * output_dim + j] = w;
        }
    }
    T::narrow_product(columns, input, output, input_dim);
}

/// Weights of a narrow layer that [`direct_forward`] transposes on the stack (4 inputs × 64
/// outputs: both presets' PointNets); wider ones go to the heap.
const DIRECT_STACK_VALUES: usize = 256;

/// The rows of [`direct_forward`] for any [`Scalar`]: `columns` is the weight transposed,
/// `[in, out]`, `in` ≥ 1. Inlined into the wider targets' copies of
/// [`narrow_product_f32`].
#[inline(always)]
pub(crate) fn narrow_product_portable<T: Scalar>(
    columns: &[T],
    input: &[T],
    output: &mut [T],
    input_dim: usize,
) {
    let output_dim = columns.len() / input_dim;
    for (input_row, output_row) in input
        .chunks_exact(input_dim)
        .zip(output.chunks_exact_mut(output_dim))
    {
        let x = input_row[0];
        for (value, &w) in output_row.iter_mut().zip(&columns[..output_dim]) {
            *value = x * w;
        }
        for (k, &x) in input_row.iter().enumerate().skip(1) {
            let column = &columns[k * output_dim..(k + 1) * output_dim];
            for (value, &w) in output_row.iter_mut().zip(column) {
                *value += x * w;
            }
        }
    }
}

/// [`narrow_product_portable`] for f32, compiled for AVX2 + FMA when run-time detection finds
/// them (the workspace builds for baseline x86-64).
pub(crate) fn narrow_product_f32(
    columns: &[f32],
    input: &[f32],
    output: &mut [f32],
    input_dim: usize,
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports AVX2 and FMA, checked just above.
            #[allow(unsafe_code)]
            unsafe {
                return narrow_product_avx2(columns, input, output, input_dim);
            }
        }
    }
    narrow_product_portable(columns, input, output, input_dim);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn narrow_product_avx2(columns: &[f32], input: &[f32], output: &mut [f32], input_dim: usize) {
    narrow_product_portable(columns, input, output, input_dim);
}

/// Caller-owned buffers of one MLP's forward pass: the output of every layer for the last
/// batch (what back-propagation needs). Grows on demand, never shrinks.
#[derive(Debug, Clone, Default)]
pub struct MlpWorkspace<T> {
    outputs: Vec<Vec<T>>,
    batch: usize,
}

impl<T: Scalar> MlpWorkspace<T> {
    /// Buffers for batches of up to `batch` samples through `shape`.
    pub fn new(shape: &MlpShape, batch: usize) -> Self {
        let mut workspace = Self {
            outputs: Vec::new(),
            batch: 0,
        };
        workspace.prepare(shape, batch);
        workspace
    }

    fn prepare(&mut self, shape: &MlpShape, batch: usize) {
        self.outputs.resize_with(shape.num_layers(), Vec::new);
        for (layer, buffer) in self.outputs.iter_mut().enumerate() {
            let needed = batch * shape.layer_dims(layer).1;
            if buffer.len() < needed {
                buffer.resize(needed, T::ZERO);
            }
        }
    }

    /// Output of layer `layer` for the last batch, `[batch, width]` (post-ELU on hidden layers).
    pub fn layer_output(&self, layer: usize, width: usize) -> &[T] {
        &self.outputs[layer][..self.batch * width]
    }

    /// Number of samples of the last forward pass.
    pub fn batch(&self) -> usize {
        self.batch
    }
}

/// An MLP that owns its parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp<T> {
    shape: MlpShape,
    parameters: Vec<T>,
}

impl<T: Scalar> Mlp<T> {
    /// PyTorch-initialised MLP of `shape`.
    pub fn new<R: Rng + ?Sized>(shape: MlpShape, rng: &mut R) -> Self {
        let mut parameters = vec![T::ZERO; shape.parameter_count()];
        shape.initialize(&mut parameters, rng);
        Self { shape, parameters }
    }

    /// An MLP from its flat parameters (layer by layer, weight `[out, in]` then bias), or
    /// `None` if the length does not match `shape`.
    pub fn from_parameters(shape: MlpShape, parameters: Vec<T>) -> Option<Self> {
        (parameters.len() == shape.parameter_count()).then_some(Self { shape, parameters })
    }

    /// The widths.
    pub fn shape(&self) -> &MlpShape {
        &self.shape
    }

    /// Flat parameters.
    pub fn parameters(&self) -> &[T] {
        &self.parameters
    }

    /// Flat parameters, mutable.
    pub fn parameters_mut(&mut self) -> &mut [T] {
        &mut self.parameters
    }

    /// Batched forward, see [`MlpShape::forward`].
    pub fn forward<'w>(
        &self,
        input: &[T],
        batch: usize,
        workspace: &'w mut MlpWorkspace<T>,
    ) -> &'w [T] {
        self.shape
            .forward(&self.parameters, input, batch, workspace)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Plain triple-loop reference of the same network.
    fn reference_forward(shape: &MlpShape, parameters: &[f64], input: &[f64]) -> Vec<f64> {
        let mut activation = input.to_vec();
        for layer in 0..shape.num_layers() {
            let (input_dim, output_dim) = shape.layer_dims(layer);
            let weight = &parameters[shape.weight_range(layer)];
            let bias = &parameters[shape.bias_range(layer)];
            let mut next = vec![0.0; output_dim];
            for (o, value) in next.iter_mut().enumerate() {
                let mut sum = bias[o];
                for i in 0..input_dim {
                    sum += weight[o * input_dim + i] * activation[i];
                }
                *value = if layer + 1 < shape.num_layers() {
                    elu(sum)
                } else {
                    sum
                };
            }
            activation = next;
        }
        activation
    }

    #[test]
    fn layout_matches_pytorch_linear_stacks() {
        let shape = MlpShape::new(74, &[512, 256, 128], 12);
        assert_eq!(shape.weight_range(0), 0..512 * 74);
        assert_eq!(shape.bias_range(0), 512 * 74..512 * 75);
        assert_eq!(shape.weight_range(1).start, 512 * 75);
        assert_eq!(
            shape.parameter_count(),
            512 * 75 + 256 * 513 + 128 * 257 + 12 * 129
        );
        assert_eq!(MlpShape::sequential_index(2), 4);
    }

    /// Through the GEMM (7 inputs) and the direct path of narrow inputs (1 to 4, a
    /// PointNet's first layer), every sample as the per-sample reference computes it.
    #[test]
    fn batched_forward_equals_per_sample_reference() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for input_dim in [7, 1, 3, DIRECT_INPUT_DIM] {
            let shape = MlpShape::new(input_dim, &[9, 5], 3);
            let mlp: Mlp<f64> = Mlp::new(shape.clone(), &mut rng);
            let batch = 6;
            let input: Vec<f64> = (0..batch * input_dim)
                .map(|_| rng.random_range(-2.0..2.0))
                .collect();
            let mut workspace = MlpWorkspace::new(&shape, 2);
            let output = mlp.forward(&input, batch, &mut workspace).to_vec();
            for sample in 0..batch {
                let expected = reference_forward(
                    &shape,
                    mlp.parameters(),
                    &input[sample * input_dim..][..input_dim],
                );
                for (a, b) in output[sample * 3..][..3].iter().zip(&expected) {
                    assert!((a - b).abs() < 1e-12, "{input_dim} inputs: {a} vs {b}");
                }
            }
            // f32 runs the CPU's vector copies of the direct path.
            let parameters: Vec<f32> = mlp.parameters().iter().map(|&p| p as f32).collect();
            let input_f32: Vec<f32> = input.iter().map(|&x| x as f32).collect();
            let mut workspace = MlpWorkspace::new(&shape, batch);
            let single = shape.forward(&parameters, &input_f32, batch, &mut workspace);
            for (a, b) in single.iter().zip(&output) {
                assert!(
                    (f64::from(*a) - b).abs() < 1e-4,
                    "{input_dim} inputs, f32: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn elu_and_its_derivative() {
        assert_eq!(elu(2.0_f64), 2.0);
        assert!((elu(-1.0_f64) - (-1.0_f64).exp_m1()).abs() < 1e-15);
        assert_eq!(elu_derivative_from_output(3.0_f64), 1.0);
        let y = elu(-0.7_f64);
        assert!((elu_derivative_from_output(y) - (-0.7_f64).exp()).abs() < 1e-15);
    }
}
