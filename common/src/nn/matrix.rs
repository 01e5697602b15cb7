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
//! `ppo.precision`; inference in the workers and on the robot stays f32.

use super::bf16::{gemm_bf16, native_kernel, Bf16Kernel};
use super::Scalar;
use faer::reborrow::ReborrowMut;
use faer::{Accum, MatMut, MatRef, Par};
use std::cell::Cell;

/// How this thread's f32 GEMMs run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GemmMode {
    /// f32 operands and sums (faer).
    #[default]
    F32,
    /// bf16 operands with f32 sums on the CPU's bf16 instructions where it has them, f32
    /// where it has none ([`bf16_native`] tells which).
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

/// The f32 GEMM of this thread's mode: `Some` when it asks for bf16 products and a kernel
/// runs them here. Called by [`Scalar::reduced_precision_gemm`] for `f32`.
pub(crate) fn f32_gemm_reduced(
    dst: MatMut<'_, f32>,
    lhs: MatRef<'_, f32>,
    rhs: MatRef<'_, f32>,
    accumulate: bool,
) -> bool {
    let kernel = match thread_gemm_mode() {
        GemmMode::F32 => return false,
        GemmMode::Bf16 => match native_kernel() {
            Some(kernel) => kernel,
            None => return false,
        },
        GemmMode::Bf16Portable => Bf16Kernel::Portable,
    };
    gemm_bf16(dst, lhs, rhs, accumulate, kernel);
    true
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
    if T::reduced_precision_gemm(dst.rb_mut(), lhs, rhs, accumulate) {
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
