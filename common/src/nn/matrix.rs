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
    assert_eq!(slice.len(), rows * cols, "row-major view of the wrong length");
    MatRef::from_row_major_slice(slice, rows, cols)
}

/// A mutable `[rows, cols]` row-major view of `slice` (exactly `rows × cols` long).
///
/// # Panics
/// If the slice length is not `rows × cols` (a programming error).
#[inline]
pub fn row_major_mut<T: Scalar>(slice: &mut [T], rows: usize, cols: usize) -> MatMut<'_, T> {
    assert_eq!(slice.len(), rows * cols, "row-major view of the wrong length");
    MatMut::from_row_major_slice_mut(slice, rows, cols)
}

/// `dst = lhs · rhs` (or `dst += lhs · rhs` when `accumulate`), on the calling thread.
///
/// # Panics
/// If the shapes do not chain (a programming error).
#[inline]
pub fn gemm<T: Scalar>(dst: MatMut<'_, T>, lhs: MatRef<'_, T>, rhs: MatRef<'_, T>, accumulate: bool) {
    let accum = if accumulate { Accum::Add } else { Accum::Replace };
    faer::linalg::matmul::matmul(dst, accum, lhs, rhs, T::ONE, Par::Seq);
}
