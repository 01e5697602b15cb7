//! Row-major batch matrices on faer.
//!
//! Every batch in the project is stored row-major as `[batch, features]`, one sample per row
//! (a PyTorch tensor's layout); weights are `[out, in]` row-major as in `nn.Linear`. These
//! helpers make faer views of such slices and run the single-threaded GEMM every layer uses;
//! callers split the batch across threads themselves (faer's own split loses on the thin
//! backward shapes).

use super::Scalar;
use faer::{Accum, MatMut, MatRef, Par};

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

/// `dst = lhs · rhs` (or `dst += lhs · rhs` when `accumulate`), on the calling thread.
///
/// # Panics
/// If the shapes do not chain (a programming error).
#[inline]
pub fn gemm<T: Scalar>(
    dst: MatMut<'_, T>,
    lhs: MatRef<'_, T>,
    rhs: MatRef<'_, T>,
    accumulate: bool,
) {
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
