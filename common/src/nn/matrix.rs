//! Row-major batch matrices on faer.
//!
//! Every batch in the project is stored row-major as `[batch, features]`, one sample per row
//! (a PyTorch tensor's layout); weights are `[out, in]` row-major as in `nn.Linear`. These
//! helpers make faer views of such slices and run the single-threaded GEMM of every layer
//! wider than a few inputs (`mlp::DIRECT_INPUT_DIM`);
//! callers split the batch across threads themselves (faer's own split loses on the thin
//! backward shapes).
//!
//! Each thread has a [`GemmMode`]: f32 GEMMs (the default, and always for `f64`), or f32
//! GEMMs with bf16 operands ([`super::bf16`]). The trainer sets it on its pool's threads from
//! `ppo.precision`; inference in the workers and on the robot stays f32. Large f32 GEMMs run
//! on the project's AVX2 kernel ([`super::f32_avx2`]) where the CPU has AVX2 but no AVX-512,
//! on faer's kernels otherwise.

use super::bf16::{gemm_bf16, native_kernel, Bf16Kernel};
use super::f32_avx2::{gemm_f32_avx2, kernel_available};
use super::Scalar;
use faer::reborrow::ReborrowMut;
use faer::{Accum, MatMut, MatRef, Par};
use std::cell::Cell;

/// How this thread's f32 GEMMs run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GemmMode {
    /// f32 operands and sums: the AVX2 kernel for large products where it runs
    /// ([`f32_avx2_kernel_runs`]), faer otherwise.
    #[default]
    F32,
    /// f32 operands and sums on faer's kernels only: the anchor the bench and the tests
    /// compare the AVX2 kernel with.
    F32Faer,
    /// bf16 operands with f32 sums on the CPU's bf16 instructions where it has them, f32
    /// ([`Self::F32`]) where it has none ([`bf16_native`] tells which).
    Bf16,
    /// bf16 operands with f32 sums in scalar code on any CPU: the numerics of [`Self::Bf16`]
    /// for tests on machines without bf16 instructions. Slow; never a training setting.
    Bf16Portable,
}

thread_local! {
    static GEMM_MODE: Cell<GemmMode> = const { Cell::new(GemmMode::F32) };
}

/// Sets how the calling thread's f32 GEMMs run (until changed; threads start at
/// [`GemmMode::F32`]).
pub fn set_thread_gemm_mode(mode: GemmMode) {
    GEMM_MODE.with(|cell| cell.set(mode));
}

/// How the calling thread's f32 GEMMs run.
pub fn thread_gemm_mode() -> GemmMode {
    GEMM_MODE.with(Cell::get)
}

/// Whether [`GemmMode::Bf16`] runs bf16 products on this CPU (true where it has AVX512-BF16),
/// rather than falling back to f32.
pub fn bf16_native() -> bool {
    native_kernel().is_some()
}

/// Whether [`GemmMode::F32`] runs the AVX2 kernel on this CPU (AVX2 and FMA, no AVX-512F)
/// for the products large enough to pay for its packing.
pub fn f32_avx2_kernel_runs() -> bool {
    kernel_available()
}

/// Fewest output rows for which the AVX2 kernel packs the weights of a layer's product: at
/// 64 rows (the workers' inference) faer's kernels were 1.2–1.5× faster, at the learner's
/// 3,072-row chunks the kernel matched or beat them (BENCHMARKS.md, twenty-second session).
const AVX2_MIN_ROWS: usize = 512;
/// Fewest values of k for which the AVX2 kernel runs whatever the rows: the weight-gradient
/// products, whose k is the batch chunk.
const AVX2_MIN_K: usize = 1024;

/// Runs the f32 GEMM of this thread's mode when it is one of the project's kernels (bf16
/// products, or the AVX2 f32 kernel) and returns true; returns false, leaving `dst` alone,
/// where faer's should run. Called by [`Scalar::own_kernel_gemm`] for `f32`.
pub(crate) fn f32_gemm_own_kernel(
    dst: MatMut<'_, f32>,
    lhs: MatRef<'_, f32>,
    rhs: MatRef<'_, f32>,
    accumulate: bool,
) -> bool {
    let bf16_kernel = match thread_gemm_mode() {
        GemmMode::F32Faer => return false,
        GemmMode::F32 => None,
        GemmMode::Bf16 => native_kernel(),
        GemmMode::Bf16Portable => Some(Bf16Kernel::Portable),
    };
    if let Some(kernel) = bf16_kernel {
        gemm_bf16(dst, lhs, rhs, accumulate, kernel);
        return true;
    }
    let large = dst.nrows() >= AVX2_MIN_ROWS || lhs.ncols() >= AVX2_MIN_K;
    if large && kernel_available() {
        gemm_f32_avx2(dst, lhs, rhs, accumulate);
        return true;
    }
    false
}

/// The checks every one of the project's GEMM kernels starts with: the shapes chain, and an
/// empty product is finished here (nothing to do, or a zero output for k = 0 without
/// `accumulate`). Returns true when nothing is left for the kernel.
///
/// # Panics
/// If the shapes do not chain (a programming error); `kernel` names the caller.
pub(crate) fn finish_empty_product(
    dst: &mut MatMut<'_, f32>,
    lhs: MatRef<'_, f32>,
    rhs: MatRef<'_, f32>,
    accumulate: bool,
    kernel: &str,
) -> bool {
    let (m, n, k) = (dst.nrows(), dst.ncols(), lhs.ncols());
    assert!(
        lhs.nrows() == m && rhs.nrows() == k && rhs.ncols() == n,
        "{kernel} GEMM shapes do not chain: [{m}, {n}] = [{}, {k}] · [{}, {}]",
        lhs.nrows(),
        rhs.nrows(),
        rhs.ncols()
    );
    if m == 0 || n == 0 {
        return true;
    }
    if k == 0 {
        if !accumulate {
            dst.fill(0.0);
        }
        return true;
    }
    false
}

/// Where a register tile's valid `[rows, cols]` corner goes in a GEMM's output: element
/// (r, c) at `ptr + r·row_stride + c·col_stride`. Shared by the project's kernels.
pub(crate) struct TileDestination {
    pub(crate) ptr: *mut f32,
    pub(crate) row_stride: isize,
    pub(crate) col_stride: isize,
    pub(crate) rows: usize,
    pub(crate) cols: usize,
}

impl TileDestination {
    /// Writes `tile[r · tile_stride + c]` to element (r, c) of the corner, or adds it when
    /// `add`, one element at a time (any strides).
    ///
    /// # Safety
    /// Every element of the corner must be valid to read and write and accessed by nothing
    /// else during the call; `tile` must hold `rows` rows of `tile_stride ≥ cols` values.
    #[allow(unsafe_code)]
    pub(crate) unsafe fn store_elements(&self, tile: &[f32], tile_stride: usize, add: bool) {
        for r in 0..self.rows {
            for c in 0..self.cols {
                let slot = self
                    .ptr
                    .offset(r as isize * self.row_stride + c as isize * self.col_stride);
                let value = tile[r * tile_stride + c];
                *slot = if add { *slot + value } else { value };
            }
        }
    }
}

/// A `[rows, cols]` row-major view of `slice` (exactly `rows × cols` long).
///
/// # Panics
/// If the slice length is not `rows × cols` (a programming error).
#[inline]
pub fn row_major<T: Scalar>(slice: &[T], rows: usize, cols: usize) -> MatRef<'_, T> {
    assert_eq!(
        slice.len(),
        rows * cols,
        "row-major view of the wrong length"
    );
    MatRef::from_row_major_slice(slice, rows, cols)
}

/// A mutable `[rows, cols]` row-major view of `slice` (exactly `rows × cols` long).
///
/// # Panics
/// If the slice length is not `rows × cols` (a programming error).
#[inline]
pub fn row_major_mut<T: Scalar>(slice: &mut [T], rows: usize, cols: usize) -> MatMut<'_, T> {
    assert_eq!(
        slice.len(),
        rows * cols,
        "row-major view of the wrong length"
    );
    MatMut::from_row_major_slice_mut(slice, rows, cols)
}

/// `dst = lhs · rhs` (or `dst += lhs · rhs` when `accumulate`), on the calling thread, in
/// the thread's [`GemmMode`].
///
/// # Panics
/// If the shapes do not chain (a programming error).
#[inline]
pub fn gemm<T: Scalar>(
    mut dst: MatMut<'_, T>,
    lhs: MatRef<'_, T>,
    rhs: MatRef<'_, T>,
    accumulate: bool,
) {
    if lhs.ncols() == 0 {
        // An empty inner dimension (an encoder of a view without that half): the product is
        // zero, whatever a kernel would make of k = 0.
        if !accumulate {
            dst.fill(T::ZERO);
        }
        return;
    }
    if T::own_kernel_gemm(dst.rb_mut(), lhs, rhs, accumulate) {
        return;
    }
    let accum = if accumulate {
        Accum::Add
    } else {
        Accum::Replace
    };
    faer::linalg::matmul::matmul(dst, accum, lhs, rhs, T::ONE, Par::Seq);
    clear_upper_simd_state();
}

/// Executes `vzeroupper` after faer's GEMM.
///
/// faer 0.24's x86 kernels (the `private-gemm-x86` crate) are hand-written AVX-512 assembly
/// that returns with the upper halves of the vector registers dirty. Every SSE-encoded
/// instruction after that (all of this workspace's code, built for baseline x86-64) then
/// pays the SSE/AVX transition penalty: measured on the target Xeon, ELU ran 60× slower
/// (140 ns instead of 2.4 ns per element) after one GEMM. Clearing the state once per GEMM
/// costs a few cycles.
#[inline]
#[allow(unsafe_code)]
fn clear_upper_simd_state() {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: `vzeroupper` only needs AVX, checked just above; it zeroes the upper
            // 128+ bits of vector registers, which no live Rust value occupies across this
            // call boundary (the compiler never keeps values in registers across it here).
            unsafe { avx_zero_upper() }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[allow(unsafe_code)]
unsafe fn avx_zero_upper() {
    std::arch::x86_64::_mm256_zeroupper();
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The products of one of the learner's layers (512 → 256 over a 3,072-row chunk: the
    /// forward pass, the input gradient and the weight gradient) in [`GemmMode::F32`] agree
    /// with faer's within f32 rounding, whichever kernel the CPU gives `F32`.
    #[test]
    fn f32_mode_agrees_with_faer_on_a_learner_layer() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut random =
            |len: usize| -> Vec<f32> { (0..len).map(|_| rng.random_range(-1.0..1.0)).collect() };
        let (rows, inputs, outputs) = (3072, 512, 256);
        let activations = random(rows * inputs);
        let weight = random(outputs * inputs);
        let output_gradient = random(rows * outputs);
        let weight_gradient_start = random(outputs * inputs);
        let run = |mode: GemmMode| {
            set_thread_gemm_mode(mode);
            let mut forward = vec![0.0_f32; rows * outputs];
            gemm(
                row_major_mut(&mut forward, rows, outputs),
                row_major(&activations, rows, inputs),
                row_major(&weight, outputs, inputs).transpose(),
                false,
            );
            let mut input_gradient = vec![0.0_f32; rows * inputs];
            gemm(
                row_major_mut(&mut input_gradient, rows, inputs),
                row_major(&output_gradient, rows, outputs),
                row_major(&weight, outputs, inputs),
                false,
            );
            let mut weight_gradient = weight_gradient_start.clone();
            gemm(
                row_major_mut(&mut weight_gradient, outputs, inputs),
                row_major(&output_gradient, rows, outputs).transpose(),
                row_major(&activations, rows, inputs),
                true,
            );
            set_thread_gemm_mode(GemmMode::F32);
            [forward, input_gradient, weight_gradient]
        };
        if !f32_avx2_kernel_runs() {
            eprintln!("F32 runs faer's kernels on this CPU: the comparison is faer with itself");
        }
        let ours = run(GemmMode::F32);
        let faer = run(GemmMode::F32Faer);
        for (name, (a, b)) in ["forward", "input gradient", "weight gradient"]
            .iter()
            .zip(ours.iter().zip(&faer))
        {
            let worst = a
                .iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs() / (1.0 + y.abs()))
                .fold(0.0_f32, f32::max);
            // Sums of up to 3,072 products of magnitude ≤ 1 in another order: a few 1e-5.
            assert!(worst < 1e-4, "{name}: worst relative difference {worst:e}");
        }
    }
}
