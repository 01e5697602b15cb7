//! The f32 GEMM of CPUs with AVX2 and FMA but no AVX-512 (issue 17): AMD Zen 1–3, Intel's
//! client cores. On a Zen 3 core (FMA peak 89 GFLOP/s measured) faer 0.24's kernels ran the
//! learner's weight-gradient products (`[out, in] += Gᵀ · X` over a 3,072-row chunk) at 47
//! GFLOP/s per core and the others at 66–69 during an update; this kernel runs them all in
//! one 6 × 16 register tile (BENCHMARKS.md, twenty-second session). On CPUs with AVX-512,
//! faer's AVX-512 kernels stay in charge.
//!
//! `C[m, n] (+)= A[m, k] · B[k, n]` runs over blocks of k ([`K_BLOCK`], or
//! [`K_BLOCK_PACKED_A`], split evenly) and of [`COL_BLOCK`] columns, then of [`ROW_BLOCK`]
//! rows. B is packed into panels of [`TILE_COLS`] columns (`[panel][k][16]`) once per block,
//! or read in place where its rows are contiguous and A has few rows. A is read in place where
//! its rows are contiguous (the tile broadcasts from six row streams) and packed into panels of
//! [`TILE_ROWS`] rows (`[panel][k][6]`) where it is column-major. Each tile sums 12
//! accumulators (6 rows × 2 vectors of 8 columns) over its block of k, then adds to or stores
//! the output, with masked loads and stores for a partial last column panel. Partial panels are
//! padded with zeros (packed) or repeat the last row (in place, never stored); sums over k are
//! f32 sums in k order within a block, block after block.

use super::matrix::{finish_empty_product, TileDestination};
use faer::reborrow::ReborrowMut;
use faer::{MatMut, MatRef};
use std::cell::RefCell;
use std::sync::OnceLock;

/// Rows of A per register tile.
pub const TILE_ROWS: usize = 6;
/// Columns of B per register tile (two 8-lane vectors).
pub const TILE_COLS: usize = 16;
/// Values of k per block where A is read in place: one B panel is 32 KiB, streamed from L2
/// with the A rows; fewer blocks mean fewer passes of the output (measured, BENCHMARKS.md).
pub const K_BLOCK: usize = 512;
/// Values of k per block where A is packed (column-major A): a B panel of 16 KiB and an A
/// panel of 6 KiB share L1.
pub const K_BLOCK_PACKED_A: usize = 256;
/// Rows of A per block (16 panels, 192 KiB at [`K_BLOCK`]): they stay in L2 while every B
/// panel of the column block passes over them.
pub const ROW_BLOCK: usize = 96;
/// Columns of B per block (1 MiB at [`K_BLOCK`], read panel by panel).
pub const COL_BLOCK: usize = 512;

/// Whether this kernel runs the calling process's f32 GEMMs: the CPU has AVX2 and FMA and no
/// AVX-512F (where faer's AVX-512 kernels are faster). Detected once.
pub fn kernel_available() -> bool {
    static AVAILABLE: OnceLock<bool> = OnceLock::new();
    *AVAILABLE.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
                && !std::arch::is_x86_feature_detected!("avx512f")
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    })
}

/// Whether the CPU can run this kernel at all (AVX2 and FMA), AVX-512 or not: the tests and
/// the bench compare it with faer wherever it can run.
pub fn kernel_runs_here() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Packing buffers of one thread, reused across calls (GEMMs run on many threads at once).
#[derive(Default)]
struct Packed {
    a: Vec<f32>,
    b: Vec<f32>,
}

thread_local! {
    static PACKED: RefCell<Packed> = RefCell::new(Packed::default());
}

/// `dst = lhs · rhs`, or `dst += lhs · rhs` when `accumulate`, on the calling thread. Narrow
/// products (fewer columns than a tile) run as `dstᵀ = rhsᵀ · lhsᵀ` when that pads less.
///
/// # Panics
/// If the shapes do not chain, or the CPU lacks AVX2 or FMA ([`kernel_runs_here`]): both
/// programming errors.
pub fn gemm_f32_avx2(
    dst: MatMut<'_, f32>,
    lhs: MatRef<'_, f32>,
    rhs: MatRef<'_, f32>,
    accumulate: bool,
) {
    assert!(
        kernel_runs_here(),
        "the AVX2 f32 GEMM needs a CPU with AVX2 and FMA"
    );
    let mut dst = dst;
    if finish_empty_product(&mut dst, lhs, rhs, accumulate, "f32") {
        return;
    }
    let (m, n) = (dst.nrows(), dst.ncols());
    let padded = |rows: usize, cols: usize| {
        rows.div_ceil(TILE_ROWS) * TILE_ROWS * cols.div_ceil(TILE_COLS) * TILE_COLS
    };
    // The cost of an orientation: its padded tile area, a third more where the output's
    // columns are not unit-stride (those tiles store element by element).
    let cost = |rows: usize, cols: usize, unit_columns: bool| {
        padded(rows, cols) * if unit_columns { 3 } else { 4 }
    };
    let transpose = cost(n, m, dst.row_stride() == 1) < cost(m, n, dst.col_stride() == 1);
    if transpose {
        product(
            dst.transpose_mut(),
            rhs.transpose(),
            lhs.transpose(),
            accumulate,
        );
    } else {
        product(dst, lhs, rhs, accumulate);
    }
}

/// A read-only strided matrix: element (i, j) at `ptr + i·row_stride + j·col_stride`.
#[derive(Clone, Copy)]
struct View {
    ptr: *const f32,
    rows: usize,
    cols: usize,
    row_stride: isize,
    col_stride: isize,
}

impl View {
    fn of(matrix: MatRef<'_, f32>) -> Self {
        Self {
            ptr: matrix.as_ptr(),
            rows: matrix.nrows(),
            cols: matrix.ncols(),
            row_stride: matrix.row_stride(),
            col_stride: matrix.col_stride(),
        }
    }

    /// The element at (`i`, `j`).
    ///
    /// # Safety
    /// `i < rows` and `j < cols`; the view's matrix outlives the call and is not written
    /// during it.
    #[inline(always)]
    #[allow(unsafe_code)]
    unsafe fn at(&self, i: usize, j: usize) -> f32 {
        debug_assert!(i < self.rows && j < self.cols);
        *self
            .ptr
            .offset(i as isize * self.row_stride + j as isize * self.col_stride)
    }
}

/// The blocked product behind [`gemm_f32_avx2`].
fn product(mut dst: MatMut<'_, f32>, lhs: MatRef<'_, f32>, rhs: MatRef<'_, f32>, accumulate: bool) {
    let (m, n, k) = (dst.nrows(), dst.ncols(), lhs.ncols());
    let b_view = View::of(rhs);
    let (a_ptr, a_row_stride, a_k_stride) = (lhs.as_ptr(), lhs.row_stride(), lhs.col_stride());
    let dst_row_stride = dst.row_stride();
    let dst_col_stride = dst.col_stride();
    let dst_ptr = dst.rb_mut().as_ptr_mut();
    // B is read in place where its rows are contiguous and few row panels reuse each of its
    // panels (packing would cost more than it saves); packed otherwise.
    let b_in_place = b_view.col_stride == 1 && m <= B_IN_PLACE_MAX_ROWS;
    // A is read in place where each row's k run is contiguous (six streams the prefetcher
    // follows); a column-major A (the weight gradients' Gᵀ) touches a new line per k and per
    // row panel, so it is packed, once per row block and k block.
    let a_packed_layout = a_k_stride != 1;
    let k_block = if a_packed_layout {
        K_BLOCK_PACKED_A
    } else {
        K_BLOCK
    };
    let k_blocks = k.div_ceil(k_block);
    let block_len = k.div_ceil(k_blocks);
    PACKED.with(|packed| {
        let mut packed = packed.borrow_mut();
        let Packed {
            a: a_packed,
            b: b_packed,
        } = &mut *packed;
        for col0 in (0..n).step_by(COL_BLOCK) {
            let block_cols = COL_BLOCK.min(n - col0);
            let col_panels = block_cols.div_ceil(TILE_COLS);
            for k0 in (0..k).step_by(block_len) {
                let len = block_len.min(k - k0);
                if !b_in_place {
                    pack_b(&b_view, k0, len, col0, block_cols, b_packed);
                }
                let add = accumulate || k0 > 0;
                for row0 in (0..m).step_by(ROW_BLOCK) {
                    let block_rows = ROW_BLOCK.min(m - row0);
                    if a_packed_layout {
                        pack_a(lhs, row0, block_rows, k0, len, a_packed);
                    }
                    for col_panel in 0..col_panels {
                        let tile_col0 = col0 + col_panel * TILE_COLS;
                        let cols = TILE_COLS.min(n - tile_col0);
                        let panel = if !b_in_place {
                            PanelB {
                                ptr: b_packed[col_panel * len * TILE_COLS..][..len * TILE_COLS]
                                    .as_ptr(),
                                k_stride: TILE_COLS as isize,
                            }
                        } else if cols == TILE_COLS {
                            // SAFETY: (k0, tile_col0) is an element of B (k0 < k, tile_col0 <
                            // n); the tile reads `len` rows of 16 columns from it, all inside B.
                            #[allow(unsafe_code)]
                            let ptr = unsafe {
                                b_view
                                    .ptr
                                    .offset(k0 as isize * b_view.row_stride + tile_col0 as isize)
                            };
                            PanelB {
                                ptr,
                                k_stride: b_view.row_stride,
                            }
                        } else {
                            // The last, partial panel: pack it alone (zero columns).
                            pack_b(&b_view, k0, len, tile_col0, cols, b_packed);
                            PanelB {
                                ptr: b_packed[..len * TILE_COLS].as_ptr(),
                                k_stride: TILE_COLS as isize,
                            }
                        };
                        for tile_row0 in (row0..row0 + block_rows).step_by(TILE_ROWS) {
                            let rows = TILE_ROWS.min(m - tile_row0);
                            // Rows past the end repeat the last row (computed, never stored).
                            let mut a_rows = [0_isize; TILE_ROWS];
                            let panel_a = if a_packed_layout {
                                for (r, offset) in a_rows.iter_mut().enumerate() {
                                    *offset = r as isize;
                                }
                                let first = (tile_row0 - row0) * len;
                                PanelA {
                                    ptr: a_packed[first..][..len * TILE_ROWS].as_ptr(),
                                    rows: a_rows,
                                    k_stride: TILE_ROWS as isize,
                                }
                            } else {
                                for (r, offset) in a_rows.iter_mut().enumerate() {
                                    *offset = (tile_row0 + r.min(rows - 1)) as isize * a_row_stride;
                                }
                                // SAFETY: k0 < k, so the offset addresses column k0 of A's
                                // first row, inside the view.
                                #[allow(unsafe_code)]
                                let ptr = unsafe { a_ptr.offset(k0 as isize * a_k_stride) };
                                PanelA {
                                    ptr,
                                    rows: a_rows,
                                    k_stride: a_k_stride,
                                }
                            };
                            // SAFETY: rows and columns [tile_row0, tile_row0 + rows) ×
                            // [tile_col0, tile_col0 + cols) lie inside `dst`, so every element
                            // the tile writes is one of its elements; `dst` is borrowed mutably
                            // for the whole call and aliases neither operand. A's row offsets
                            // name rows below m and its k offsets run over k0..k0 + len ≤ k;
                            // B's panel holds `len` rows of 16 columns (packed, or in place).
                            #[allow(unsafe_code)]
                            unsafe {
                                let out = TileDestination {
                                    ptr: dst_ptr.offset(
                                        tile_row0 as isize * dst_row_stride
                                            + tile_col0 as isize * dst_col_stride,
                                    ),
                                    row_stride: dst_row_stride,
                                    col_stride: dst_col_stride,
                                    rows,
                                    cols,
                                };
                                run_tile(len, &panel_a, &panel, &out, add);
                            }
                        }
                    }
                }
            }
        }
    });
}

/// Most rows of A for which B is read in place (row-major B only): the weight-gradient
/// products (`[out, in] += Gᵀ · X`, out ≤ 512) then pack nothing. Measured on their shapes with
/// two threads: 1.1–1.4× faer in place, 0.8–1.3× with B packed (BENCHMARKS.md,
/// twenty-second session).
const B_IN_PLACE_MAX_ROWS: usize = 512;

/// The A side of a tile: element (r, p) at `ptr + rows[r] + p·k_stride`.
struct PanelA {
    ptr: *const f32,
    rows: [isize; TILE_ROWS],
    k_stride: isize,
}

/// The B side of a tile: element (p, c) at `ptr + p·k_stride + c`, 16 columns.
struct PanelB {
    ptr: *const f32,
    k_stride: isize,
}

/// Packs rows `row0..row0 + rows` and k `k0..k0 + len` of A (column-major: each k's rows
/// contiguous) into panels of [`TILE_ROWS`] rows, `out[panel][p][r]`, rows past the end zero.
fn pack_a(a: MatRef<'_, f32>, row0: usize, rows: usize, k0: usize, len: usize, out: &mut Vec<f32>) {
    let view = View::of(a);
    let panels = rows.div_ceil(TILE_ROWS);
    out.clear();
    out.resize(panels * len * TILE_ROWS, 0.0);
    for panel in 0..panels {
        let first = row0 + panel * TILE_ROWS;
        let panel_rows = TILE_ROWS.min(row0 + rows - first);
        let dst = &mut out[panel * len * TILE_ROWS..][..len * TILE_ROWS];
        for (p, dst_col) in dst.chunks_exact_mut(TILE_ROWS).enumerate() {
            for (r, slot) in dst_col.iter_mut().enumerate().take(panel_rows) {
                // SAFETY: first + r < row0 + rows ≤ a.rows and k0 + p < k0 + len ≤ a.cols.
                #[allow(unsafe_code)]
                let value = unsafe { view.at(first + r, k0 + p) };
                *slot = value;
            }
        }
    }
}

/// Packs k `k0..k0 + len` and columns `col0..col0 + cols` of B into panels of
/// [`TILE_COLS`] columns, `out[panel][p][c]`, columns past the end zero.
fn pack_b(b: &View, k0: usize, len: usize, col0: usize, cols: usize, out: &mut Vec<f32>) {
    let panels = cols.div_ceil(TILE_COLS);
    out.clear();
    out.resize(panels * len * TILE_COLS, 0.0);
    for panel in 0..panels {
        let first = col0 + panel * TILE_COLS;
        let panel_cols = TILE_COLS.min(col0 + cols - first);
        let dst = &mut out[panel * len * TILE_COLS..][..len * TILE_COLS];
        if b.row_stride == 1 && b.col_stride != 1 {
            // Each column's k run is contiguous: read columns, write with stride TILE_COLS.
            for c in 0..panel_cols {
                for p in 0..len {
                    // SAFETY: k0 + p < k0 + len ≤ b.rows and first + c < col0 + cols ≤ b.cols.
                    #[allow(unsafe_code)]
                    let value = unsafe { b.at(k0 + p, first + c) };
                    dst[p * TILE_COLS + c] = value;
                }
            }
        } else {
            for (p, dst_row) in dst.chunks_exact_mut(TILE_COLS).enumerate() {
                for (c, slot) in dst_row.iter_mut().enumerate().take(panel_cols) {
                    // SAFETY: as above.
                    #[allow(unsafe_code)]
                    let value = unsafe { b.at(k0 + p, first + c) };
                    *slot = value;
                }
            }
        }
    }
}

/// Runs one tile: `out[r, c] (+)= Σ_p a[p][r] · b[p][c]` for r < rows, c < cols.
///
/// # Safety
/// Every element of `out` must be valid to read and write and accessed by nothing else during
/// the call; `rows ≤ TILE_ROWS`, `cols ≤ TILE_COLS`; the CPU must have AVX2 and FMA.
#[allow(unsafe_code)]
unsafe fn run_tile(len: usize, a: &PanelA, b: &PanelB, out: &TileDestination, add: bool) {
    assert!(
        out.rows <= TILE_ROWS && out.cols <= TILE_COLS,
        "an f32 tile larger than the kernel's"
    );
    #[cfg(target_arch = "x86_64")]
    {
        if out.col_stride == 1 {
            avx2::tile(len, a, b, out.ptr, out.row_stride, out.rows, out.cols, add);
            return;
        }
        let mut tile = [0.0_f32; TILE_ROWS * TILE_COLS];
        avx2::tile(
            len,
            a,
            b,
            tile.as_mut_ptr(),
            TILE_COLS as isize,
            TILE_ROWS,
            TILE_COLS,
            false,
        );
        out.store_elements(&tile, TILE_COLS, add);
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (len, a, b, out, add);
        unreachable!("the AVX2 kernel only exists on x86-64");
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2 {
    use super::{PanelA, PanelB, TILE_COLS, TILE_ROWS};
    use std::arch::x86_64::{
        __m256, __m256i, _mm256_add_ps, _mm256_broadcast_ss, _mm256_cmpgt_epi32, _mm256_fmadd_ps,
        _mm256_loadu_ps, _mm256_maskload_ps, _mm256_maskstore_ps, _mm256_set1_epi32,
        _mm256_setr_epi32, _mm256_setzero_ps, _mm256_storeu_ps, _mm256_zeroupper, _mm_prefetch,
        _MM_HINT_T0,
    };

    /// `out (+)= a · b` over `len` values of k: 12 accumulators (6 rows × 2 vectors of
    /// 8 columns), two loads of B and six broadcasts of A per k. Writes the `[rows, cols]`
    /// corner of the tile at `out` (rows `out_row_stride` apart, unit column stride), with
    /// masked loads and stores past `cols`.
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA; `a` and `b` must address `len` values of k of 6 rows
    /// and 16 columns, and `out` to a `[rows, cols]` block valid to read and write;
    /// `rows ≤ TILE_ROWS`, `cols ≤ TILE_COLS`.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn tile(
        len: usize,
        a: &PanelA,
        b: &PanelB,
        out: *mut f32,
        out_row_stride: isize,
        rows: usize,
        cols: usize,
        add: bool,
    ) {
        // The output's lines are needed after the k loop; fetch them while it runs (a block
        // of a large output is far from L1 by the time its next k block comes).
        for r in 0..rows {
            // SAFETY: prefetches never fault; the addresses are the tile's own rows.
            let slot = out.offset(r as isize * out_row_stride);
            _mm_prefetch::<_MM_HINT_T0>(slot.cast());
            _mm_prefetch::<_MM_HINT_T0>(slot.wrapping_add(cols - 1).cast());
        }
        let mut acc: [[__m256; 2]; TILE_ROWS] = [[_mm256_setzero_ps(); 2]; TILE_ROWS];
        let a_rows = a.rows;
        let mut a_col = a.ptr;
        let mut b_row = b.ptr;
        for _ in 0..len {
            // SAFETY (whole loop body): fewer than `len` steps keep every offset inside the
            // panels the caller guarantees; unaligned loads need no alignment.
            let b_low = _mm256_loadu_ps(b_row);
            let b_high = _mm256_loadu_ps(b_row.add(8));
            for (r, row) in acc.iter_mut().enumerate() {
                let a_value = _mm256_broadcast_ss(&*a_col.offset(a_rows[r]));
                row[0] = _mm256_fmadd_ps(a_value, b_low, row[0]);
                row[1] = _mm256_fmadd_ps(a_value, b_high, row[1]);
            }
            a_col = a_col.wrapping_offset(a.k_stride);
            b_row = b_row.wrapping_offset(b.k_stride);
        }
        if cols == TILE_COLS {
            for (r, row) in acc.iter().enumerate().take(rows) {
                // SAFETY: r < rows and TILE_COLS floats per row of the caller's block.
                let slot = out.offset(r as isize * out_row_stride);
                let (low, high) = if add {
                    (
                        _mm256_add_ps(_mm256_loadu_ps(slot), row[0]),
                        _mm256_add_ps(_mm256_loadu_ps(slot.add(8)), row[1]),
                    )
                } else {
                    (row[0], row[1])
                };
                _mm256_storeu_ps(slot, low);
                _mm256_storeu_ps(slot.add(8), high);
            }
        } else {
            let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
            let mask = |first: usize| -> __m256i {
                let count = cols.saturating_sub(first) as i32;
                _mm256_cmpgt_epi32(_mm256_set1_epi32(count), lanes)
            };
            let (mask_low, mask_high) = (mask(0), mask(8));
            for (r, row) in acc.iter().enumerate().take(rows) {
                // SAFETY: r < rows; the masks touch only columns below `cols` (masked-off
                // lanes are neither read nor written, and never fault).
                let slot = out.offset(r as isize * out_row_stride);
                let high_slot = slot.wrapping_add(8);
                let (low, high) = if add {
                    (
                        _mm256_add_ps(_mm256_maskload_ps(slot, mask_low), row[0]),
                        _mm256_add_ps(_mm256_maskload_ps(high_slot, mask_high), row[1]),
                    )
                } else {
                    (row[0], row[1])
                };
                _mm256_maskstore_ps(slot, mask_low, low);
                if cols > 8 {
                    _mm256_maskstore_ps(high_slot, mask_high, high);
                }
            }
        }
        // The caller's code is SSE-encoded (baseline x86-64): leave the upper halves clean.
        _mm256_zeroupper();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random(rng: &mut ChaCha8Rng, rows: usize, cols: usize) -> Mat<f32> {
        Mat::from_fn(rows, cols, |_, _| rng.random_range(-2.0..2.0))
    }

    /// True, after saying so, where this CPU cannot run the kernel (the test then passes
    /// without checking anything).
    fn skipped_without_the_kernel() -> bool {
        if !kernel_runs_here() {
            eprintln!("skipped: this CPU has no AVX2 and FMA, the kernel cannot run here");
        }
        !kernel_runs_here()
    }

    /// Storage for a random `[rows, cols]` operand: itself (column-major), or its transpose
    /// when `transposed`, so that [`view`] gives it row-major strides.
    fn stored(rng: &mut ChaCha8Rng, rows: usize, cols: usize, transposed: bool) -> Mat<f32> {
        if transposed {
            random(rng, cols, rows)
        } else {
            random(rng, rows, cols)
        }
    }

    /// The `[rows, cols]` operand kept by [`stored`].
    fn view(store: &Mat<f32>, transposed: bool) -> MatRef<'_, f32> {
        if transposed {
            store.as_ref().transpose()
        } else {
            store.as_ref()
        }
    }

    /// Checks `dst` (after `dst (+)= lhs · rhs` from `start`) against the f64 product: each
    /// output within 4·k·ε of Σ|a||b| (an f32 sum's rounding bound, with room).
    fn check(
        dst: MatRef<'_, f32>,
        start: MatRef<'_, f32>,
        lhs: MatRef<'_, f32>,
        rhs: MatRef<'_, f32>,
        label: &str,
    ) {
        let k = lhs.ncols();
        for i in 0..dst.nrows() {
            for j in 0..dst.ncols() {
                let mut exact = f64::from(start[(i, j)]);
                let mut scale = f64::from(start[(i, j)].abs());
                for p in 0..k {
                    let product = f64::from(lhs[(i, p)]) * f64::from(rhs[(p, j)]);
                    exact += product;
                    scale += product.abs();
                }
                let error = (f64::from(dst[(i, j)]) - exact).abs();
                let allowed = 4.0 * (k as f64 + 1.0) * f64::from(f32::EPSILON) * scale + 1e-30;
                assert!(
                    error <= allowed,
                    "{label}: ({i}, {j}) is {} against {exact} (error {error:e}, allowed {allowed:e})",
                    dst[(i, j)]
                );
            }
        }
    }

    /// Every path of the kernel against the f64 product: partial tiles in both directions,
    /// several k, row and column blocks, k blocks of unequal length, B read in place and
    /// packed, row- and column-major operands, an output with unit row stride (written
    /// through the tile buffer, or transposed), and accumulation.
    #[test]
    fn the_kernel_equals_the_exact_product_on_every_path() {
        if skipped_without_the_kernel() {
            return;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for &(m, k, n) in &[
            (1, 1, 1),
            (5, 3, 17),
            (6, 256, 16),
            (12, 700, 40),
            (13, 257, 33),
            (100, 520, 530),
            (200, 30, 12),
            (97, 1030, 29),
        ] {
            for lhs_transposed in [false, true] {
                for rhs_transposed in [false, true] {
                    for dst_transposed in [false, true] {
                        for accumulate in [false, true] {
                            let lhs_store = stored(&mut rng, m, k, lhs_transposed);
                            let rhs_store = stored(&mut rng, k, n, rhs_transposed);
                            let lhs = view(&lhs_store, lhs_transposed);
                            let rhs = view(&rhs_store, rhs_transposed);
                            let mut dst_store = stored(&mut rng, m, n, dst_transposed);
                            let start = view(&dst_store, dst_transposed).to_owned();
                            let dst = if dst_transposed {
                                dst_store.as_mut().transpose_mut()
                            } else {
                                dst_store.as_mut()
                            };
                            gemm_f32_avx2(dst, lhs, rhs, accumulate);
                            let zero = Mat::<f32>::zeros(m, n);
                            let result = view(&dst_store, dst_transposed).to_owned();
                            check(
                                result.as_ref(),
                                if accumulate { start.as_ref() } else { zero.as_ref() },
                                lhs,
                                rhs,
                                &format!("[{m}, {k}] · [{k}, {n}], lhsᵀ {lhs_transposed}, rhsᵀ {rhs_transposed}, dstᵀ {dst_transposed}, accumulate {accumulate}"),
                            );
                        }
                    }
                }
            }
        }
    }

    /// Submatrix views (row strides longer than the row) and k = 0 (a zero product, or
    /// nothing added).
    #[test]
    fn strided_views_and_an_empty_inner_dimension() {
        if skipped_without_the_kernel() {
            return;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let big_lhs = random(&mut rng, 40, 90);
        let big_rhs = random(&mut rng, 90, 70);
        let lhs = big_lhs.as_ref().submatrix(3, 5, 31, 60);
        let rhs = big_rhs.as_ref().submatrix(5, 9, 60, 45);
        let mut big_dst = random(&mut rng, 50, 60);
        let start = big_dst.as_ref().submatrix(2, 4, 31, 45).to_owned();
        gemm_f32_avx2(big_dst.as_mut().submatrix_mut(2, 4, 31, 45), lhs, rhs, true);
        check(
            big_dst.as_ref().submatrix(2, 4, 31, 45),
            start.as_ref(),
            lhs,
            rhs,
            "submatrices",
        );
        // Outside the submatrix nothing moved.
        let mut again = big_dst.clone();
        gemm_f32_avx2(again.as_mut().submatrix_mut(2, 4, 31, 45), lhs, rhs, false);
        assert_eq!(again[(0, 0)], big_dst[(0, 0)]);
        assert_eq!(again[(33, 49)], big_dst[(33, 49)]);

        let empty_lhs = Mat::<f32>::zeros(7, 0);
        let empty_rhs = Mat::<f32>::zeros(0, 9);
        let mut dst = random(&mut rng, 7, 9);
        let before = dst.clone();
        gemm_f32_avx2(dst.as_mut(), empty_lhs.as_ref(), empty_rhs.as_ref(), true);
        assert_eq!(dst, before);
        gemm_f32_avx2(dst.as_mut(), empty_lhs.as_ref(), empty_rhs.as_ref(), false);
        assert!(dst.col_iter().all(|col| col.iter().all(|&v| v == 0.0)));
    }

    /// NaN and infinities in an operand reach the outputs they touch, as in any f32 GEMM
    /// (the learner's NaN guard downstream sees them), and no others.
    #[test]
    fn non_finite_operands_reach_only_their_outputs() {
        if skipped_without_the_kernel() {
            return;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut lhs = random(&mut rng, 20, 30);
        let rhs = random(&mut rng, 30, 20);
        lhs[(4, 7)] = f32::NAN;
        let mut dst = Mat::<f32>::zeros(20, 20);
        gemm_f32_avx2(dst.as_mut(), lhs.as_ref(), rhs.as_ref(), false);
        for i in 0..20 {
            for j in 0..20 {
                assert_eq!(dst[(i, j)].is_nan(), i == 4, "({i}, {j})");
            }
        }
    }
}
