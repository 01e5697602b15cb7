//! GEMM with bfloat16 operands and f32 accumulation (issue 17): the arithmetic of PyTorch's
//! CPU autocast for linear layers. Both operands are rounded to bf16 (round to nearest even),
//! every product is exact in f32 and every sum is an f32 sum; weights, gradients, optimiser
//! state and every reduction outside the GEMMs stay f32.
//!
//! Two kernels compute the same packed products:
//! - [`Bf16Kernel::Avx512`]: `vdpbf16ps` (AVX512-BF16, e.g. AMD Zen 4, Intel Cooper Lake and
//!   Sapphire Rapids), a 12 × 32 register tile, chosen at run time where the CPU has it;
//! - [`Bf16Kernel::Portable`]: the same operations in scalar Rust, on any CPU. It is the
//!   reference the vector kernel is tested against, and lets the tests of bf16 *numerics*
//!   (gradients, learning) run on machines without the instruction. It is slow: training
//!   never selects it.
//!
//! Layout: the product `C[m, n] (+)= A[m, k] · B[k, n]` runs over blocks of
//! [`K_BLOCK_PAIRS`] pairs of k. A is packed into panels of [`TILE_ROWS`] rows, B into panels
//! of [`TILE_COLS`] columns; each packed word holds two consecutive k of one row (of A) or
//! column (of B) as two bf16, the operand layout of `vdpbf16ps`. Odd k and partial panels are
//! padded with zeros, which add nothing.

use super::matrix::{finish_empty_product, TileDestination};
use faer::reborrow::ReborrowMut;
use faer::{MatMut, MatRef};
use std::cell::RefCell;

/// Rows of A per register tile.
pub const TILE_ROWS: usize = 12;
/// Columns of B per register tile (two 16-lane vectors).
pub const TILE_COLS: usize = 32;
/// Pairs of k per block: 1024 values of k. A's 12-row panel (24 KiB) stays in L1 and B's
/// 32-column panel (64 KiB) in L2; fewer blocks mean fewer passes of the accumulating output
/// through memory, which dominated the weight-gradient products (k = the batch) at 128 pairs
/// (measured with the paper's layer shapes, BENCHMARKS.md).
pub const K_BLOCK_PAIRS: usize = 512;

/// `x` rounded to bfloat16 (round to nearest, ties to even; NaN stays a quiet NaN, ±∞ stays
/// ±∞), as its 16 bits.
#[inline]
pub fn f32_to_bf16(x: f32) -> u16 {
    let bits = x.to_bits();
    if x.is_nan() {
        return ((bits >> 16) as u16) | 0x0040;
    }
    let rounding = 0x7FFF + ((bits >> 16) & 1);
    (bits.wrapping_add(rounding) >> 16) as u16
}

/// The f32 value of a bfloat16 (exact).
#[inline]
pub fn bf16_to_f32(b: u16) -> f32 {
    f32::from_bits(u32::from(b) << 16)
}

/// Which bf16 kernel runs the products.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bf16Kernel {
    /// `vdpbf16ps` on AVX512-BF16 (detected at run time).
    Avx512,
    /// Scalar Rust: the reference, on any CPU.
    Portable,
}

/// The fastest bf16 kernel this CPU runs, or `None` where it has no bf16 instructions (the
/// caller then keeps f32).
pub fn native_kernel() -> Option<Bf16Kernel> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bf16")
        {
            return Some(Bf16Kernel::Avx512);
        }
    }
    None
}

/// Packing buffers of one thread, reused across calls (GEMMs run on many threads at once).
#[derive(Default)]
struct Packed {
    a: Vec<u32>,
    b: Vec<u32>,
    words: Vec<u32>,
}

thread_local! {
    static PACKED: RefCell<Packed> = RefCell::new(Packed::default());
}

/// Two bf16 in one word: `low` in bits 0–15 (the even k), `high` in bits 16–31.
#[inline(always)]
fn pair(low: f32, high: f32) -> u32 {
    u32::from(f32_to_bf16(low)) | (u32::from(f32_to_bf16(high)) << 16)
}

/// `dst = lhs · rhs`, or `dst += lhs · rhs` when `accumulate`, in bf16 products with f32
/// sums, on the calling thread. Narrow products (fewer columns than a tile) run as
/// `dstᵀ = rhsᵀ · lhsᵀ` when that pads less.
///
/// # Panics
/// If the shapes do not chain (a programming error).
pub fn gemm_bf16(
    dst: MatMut<'_, f32>,
    lhs: MatRef<'_, f32>,
    rhs: MatRef<'_, f32>,
    accumulate: bool,
    kernel: Bf16Kernel,
) {
    let mut dst = dst;
    if finish_empty_product(&mut dst, lhs, rhs, accumulate, "bf16") {
        return;
    }
    let (m, n) = (dst.nrows(), dst.ncols());
    let padded = |rows: usize, cols: usize| {
        rows.div_ceil(TILE_ROWS) * TILE_ROWS * cols.div_ceil(TILE_COLS) * TILE_COLS
    };
    let vector = kernel == Bf16Kernel::Avx512 && native_kernel() == Some(Bf16Kernel::Avx512);
    if padded(n, m) < padded(m, n) {
        product(
            dst.transpose_mut(),
            rhs.transpose(),
            lhs.transpose(),
            accumulate,
            vector,
        );
    } else {
        product(dst, lhs, rhs, accumulate, vector);
    }
}

/// The blocked product behind [`gemm_bf16`]; `vector` selects the AVX512-BF16 packers and
/// kernel (the caller checked the CPU has them).
fn product(
    mut dst: MatMut<'_, f32>,
    lhs: MatRef<'_, f32>,
    rhs: MatRef<'_, f32>,
    accumulate: bool,
    vector: bool,
) {
    let (m, n, k) = (dst.nrows(), dst.ncols(), lhs.ncols());
    // A's rows and B's columns are the "outer" index of each operand, k the inner one.
    let a_operand = Operand {
        ptr: lhs.as_ptr(),
        outer_len: m,
        outer_stride: lhs.row_stride(),
        k_len: k,
        k_stride: lhs.col_stride(),
    };
    let b_operand = Operand {
        ptr: rhs.as_ptr(),
        outer_len: n,
        outer_stride: rhs.col_stride(),
        k_len: k,
        k_stride: rhs.row_stride(),
    };
    let dst_row_stride = dst.row_stride();
    let dst_col_stride = dst.col_stride();
    let dst_ptr = dst.rb_mut().as_ptr_mut();
    PACKED.with(|packed| {
        let mut packed = packed.borrow_mut();
        let Packed { a, b, words } = &mut *packed;
        let row_panels = m.div_ceil(TILE_ROWS);
        let col_panels = n.div_ceil(TILE_COLS);
        let k_pairs = k.div_ceil(2);
        let mut first_pair = 0;
        while first_pair < k_pairs {
            let block_pairs = K_BLOCK_PAIRS.min(k_pairs - first_pair);
            let a_layout = a_operand.pack_a(first_pair, block_pairs, vector, a);
            b_operand.pack_b(first_pair, block_pairs, vector, b, words);
            let add = accumulate || first_pair > 0;
            for row_panel in 0..row_panels {
                let row0 = row_panel * TILE_ROWS;
                let rows = TILE_ROWS.min(m - row0);
                let a_panel = &a[row0 * a_layout.row_stride..];
                for col_panel in 0..col_panels {
                    let b_panel =
                        &b[col_panel * block_pairs * TILE_COLS..][..block_pairs * TILE_COLS];
                    let col0 = col_panel * TILE_COLS;
                    let cols = TILE_COLS.min(n - col0);
                    let panels = Panels {
                        pairs: block_pairs,
                        a: a_panel,
                        a_layout,
                        b: b_panel,
                    };
                    // SAFETY: rows and columns [row0, row0 + rows) × [col0, col0 + cols)
                    // lie inside `dst`, so every element the tile writes, at
                    // dst_ptr + (row0 + r)·row_stride + (col0 + c)·col_stride, is one of
                    // its elements; `dst` is borrowed mutably for the whole call and
                    // aliases neither operand.
                    #[allow(unsafe_code)]
                    unsafe {
                        let out = dst_ptr.offset(
                            row0 as isize * dst_row_stride + col0 as isize * dst_col_stride,
                        );
                        let block = TileDestination {
                            ptr: out,
                            row_stride: dst_row_stride,
                            col_stride: dst_col_stride,
                            rows,
                            cols,
                        };
                        tile_product(&panels, vector, &block, add);
                    }
                }
            }
            first_pair += block_pairs;
        }
    });
}

/// Where a packed A block keeps row `r`, pair `p`: word `r·row_stride + p·pair_stride`.
#[derive(Debug, Clone, Copy)]
struct ALayout {
    row_stride: usize,
    pair_stride: usize,
}

/// One register tile's operands: `pairs` pairs of k of 12 rows of A (from `a`, laid out by
/// `a_layout`) and of one 32-column panel of B (`b`, `[p][c]`).
struct Panels<'p> {
    pairs: usize,
    a: &'p [u32],
    a_layout: ALayout,
    b: &'p [u32],
}

/// One operand as its outer index (A's rows, B's columns) and k, with element strides: the
/// packers read it in whichever order is contiguous.
struct Operand {
    ptr: *const f32,
    outer_len: usize,
    outer_stride: isize,
    k_len: usize,
    k_stride: isize,
}

impl Operand {
    /// The element at (`outer`, `k`), 0 past the end of k (the pad of an odd k).
    #[inline(always)]
    #[allow(unsafe_code)]
    fn at(&self, outer: usize, k: usize) -> f32 {
        if k >= self.k_len {
            return 0.0;
        }
        debug_assert!(outer < self.outer_len);
        // SAFETY: `outer < outer_len` (every caller loops below it) and `k < k_len` (checked
        // above), so the offset addresses an element of the faer view this operand was made
        // from, which outlives the GEMM call and is not written during it.
        unsafe {
            *self
                .ptr
                .offset(outer as isize * self.outer_stride + k as isize * self.k_stride)
        }
    }

    /// Elements (`outer`, k) for k in `k_start..k_start + len` when k is contiguous.
    #[allow(unsafe_code)]
    fn k_run(&self, outer: usize, k_start: usize, len: usize) -> &[f32] {
        assert!(self.k_stride == 1 && outer < self.outer_len && k_start + len <= self.k_len);
        // SAFETY: with unit k stride the `len` elements from (outer, k_start) are adjacent
        // and inside the view (asserted above), which outlives this operand.
        unsafe {
            std::slice::from_raw_parts(
                self.ptr
                    .offset(outer as isize * self.outer_stride + k_start as isize),
                len,
            )
        }
    }

    /// Elements (o, `k`) for every outer index o when the outer index is contiguous.
    #[allow(unsafe_code)]
    fn outer_run(&self, k: usize) -> &[f32] {
        assert!(self.outer_stride == 1 && k < self.k_len);
        // SAFETY: with unit outer stride the `outer_len` elements of column k are adjacent
        // and inside the view (asserted above), which outlives this operand.
        unsafe {
            std::slice::from_raw_parts(self.ptr.offset(k as isize * self.k_stride), self.outer_len)
        }
    }

    /// Packs pairs `first_pair..first_pair + block_pairs` of k of A, rows padded with zeros
    /// to whole tiles: row-major words when k is contiguous, pair-major otherwise.
    fn pack_a(
        &self,
        first_pair: usize,
        block_pairs: usize,
        vector: bool,
        out: &mut Vec<u32>,
    ) -> ALayout {
        let rows = self.outer_len.div_ceil(TILE_ROWS) * TILE_ROWS;
        out.clear();
        out.resize(rows * block_pairs, 0);
        let k0 = 2 * first_pair;
        if self.k_stride == 1 {
            let len = (2 * block_pairs).min(self.k_len - k0);
            for o in 0..self.outer_len {
                convert_run(
                    self.k_run(o, k0, len),
                    &mut out[o * block_pairs..][..block_pairs],
                    vector,
                );
            }
            ALayout {
                row_stride: block_pairs,
                pair_stride: 1,
            }
        } else {
            for p in 0..block_pairs {
                self.interleave_outer(k0 + 2 * p, &mut out[p * rows..][..self.outer_len], vector);
            }
            ALayout {
                row_stride: 1,
                pair_stride: rows,
            }
        }
    }

    /// Packs pairs `first_pair..first_pair + block_pairs` of k of B into panels of
    /// [`TILE_COLS`] columns: word `[c / 32][p][c % 32]`.
    fn pack_b(
        &self,
        first_pair: usize,
        block_pairs: usize,
        vector: bool,
        out: &mut Vec<u32>,
        words: &mut Vec<u32>,
    ) {
        let panels = self.outer_len.div_ceil(TILE_COLS);
        out.clear();
        out.resize(panels * block_pairs * TILE_COLS, 0);
        let k0 = 2 * first_pair;
        let slot = |c: usize, p: usize| {
            (c / TILE_COLS) * block_pairs * TILE_COLS + p * TILE_COLS + c % TILE_COLS
        };
        if self.outer_stride == 1 || self.k_stride != 1 {
            words.resize(self.outer_len, 0);
            for p in 0..block_pairs {
                self.interleave_outer(k0 + 2 * p, &mut words[..self.outer_len], vector);
                for (c, &word) in words[..self.outer_len].iter().enumerate() {
                    out[slot(c, p)] = word;
                }
            }
        } else {
            let len = (2 * block_pairs).min(self.k_len - k0);
            words.resize(block_pairs, 0);
            for c in 0..self.outer_len {
                convert_run(self.k_run(c, k0, len), &mut words[..block_pairs], vector);
                for (p, &word) in words[..block_pairs].iter().enumerate() {
                    out[slot(c, p)] = word;
                }
            }
        }
    }

    /// `out[o] = pair(at(o, k), at(o, k + 1))` for every outer index o.
    fn interleave_outer(&self, k: usize, out: &mut [u32], vector: bool) {
        if self.outer_stride == 1 {
            let low = self.outer_run(k);
            let high = (k + 1 < self.k_len).then(|| self.outer_run(k + 1));
            interleave(low, high, out, vector);
        } else {
            for (o, word) in out.iter_mut().enumerate() {
                *word = pair(self.at(o, k), self.at(o, k + 1));
            }
        }
    }
}

/// `words[i] = pair(src[2i], src[2i + 1])`, zeros past the end of `src`.
fn convert_run(src: &[f32], words: &mut [u32], vector: bool) {
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if vector {
        // SAFETY: `vector` is only set where the CPU has AVX-512F and AVX512-BF16.
        #[allow(unsafe_code)]
        unsafe {
            done = avx512::convert_run(src, words);
        }
    }
    let _ = vector;
    for (i, word) in words.iter_mut().enumerate().skip(done) {
        let low = src.get(2 * i).copied().unwrap_or(0.0);
        let high = src.get(2 * i + 1).copied().unwrap_or(0.0);
        *word = pair(low, high);
    }
}

/// `out[i] = pair(low[i], high[i])` (`high` absent: zeros).
fn interleave(low: &[f32], high: Option<&[f32]>, out: &mut [u32], vector: bool) {
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if vector {
        if let Some(high) = high {
            // SAFETY: `vector` is only set where the CPU has AVX-512F and AVX512-BF16.
            #[allow(unsafe_code)]
            unsafe {
                done = avx512::interleave(low, high, out);
            }
        }
    }
    let _ = vector;
    for (i, word) in out.iter_mut().enumerate().skip(done) {
        *word = pair(low[i], high.map_or(0.0, |h| h[i]));
    }
}

/// Runs one tile: `out[r, c] (+)= Σ_p a[r, p] · b[p, c]` for r < rows, c < cols.
///
/// # Safety
/// Every element of `out` must be valid to read and write and accessed by nothing else
/// during the call; `rows ≤ TILE_ROWS`, `cols ≤ TILE_COLS`; `vector` only where the CPU has
/// AVX-512F and AVX512-BF16.
#[allow(unsafe_code)]
unsafe fn tile_product(panels: &Panels<'_>, vector: bool, out: &TileDestination, add: bool) {
    let needed_a = (TILE_ROWS - 1) * panels.a_layout.row_stride
        + panels.pairs.saturating_sub(1) * panels.a_layout.pair_stride
        + 1;
    assert!(
        panels.a.len() >= needed_a
            && panels.b.len() == panels.pairs * TILE_COLS
            && out.rows <= TILE_ROWS
            && out.cols <= TILE_COLS,
        "bf16 panels of the wrong length"
    );
    let mut tile = [0.0_f32; TILE_ROWS * TILE_COLS];
    let mut stored = false;
    #[cfg(target_arch = "x86_64")]
    if vector {
        avx512::tile(
            panels.pairs,
            panels.a.as_ptr(),
            panels.a_layout.row_stride,
            panels.a_layout.pair_stride,
            panels.b.as_ptr(),
            tile.as_mut_ptr(),
        );
        if out.col_stride == 1 {
            avx512::store(&tile, out.ptr, out.row_stride, out.rows, out.cols, add);
            stored = true;
        }
    }
    if !vector {
        portable_tile(panels, &mut tile);
    }
    if !stored {
        out.store_elements(&tile, TILE_COLS, add);
    }
}

/// The scalar tile: per output, for each pair, `acc += a_high·b_high`, then `acc += a_low·b_low`
/// (products of two bf16 are exact in f32), the order of `vdpbf16ps`.
fn portable_tile(panels: &Panels<'_>, tile: &mut [f32; TILE_ROWS * TILE_COLS]) {
    let ALayout {
        row_stride,
        pair_stride,
    } = panels.a_layout;
    for p in 0..panels.pairs {
        let b_words = &panels.b[p * TILE_COLS..][..TILE_COLS];
        for r in 0..TILE_ROWS {
            let a_word = panels.a[r * row_stride + p * pair_stride];
            let a_low = bf16_to_f32(a_word as u16);
            let a_high = bf16_to_f32((a_word >> 16) as u16);
            let row = &mut tile[r * TILE_COLS..][..TILE_COLS];
            for (acc, &b_word) in row.iter_mut().zip(b_words) {
                let b_low = bf16_to_f32(b_word as u16);
                let b_high = bf16_to_f32((b_word >> 16) as u16);
                *acc += a_high * b_high;
                *acc += a_low * b_low;
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx512 {
    use super::{TILE_COLS, TILE_ROWS};
    use std::arch::x86_64::{
        __m256bh, __m256i, __m512, __m512bh, __m512i, _mm512_add_ps, _mm512_cvtepu16_epi32,
        _mm512_cvtne2ps_pbh, _mm512_cvtneps_pbh, _mm512_dpbf16_ps, _mm512_loadu_ps,
        _mm512_loadu_si512, _mm512_mask_storeu_ps, _mm512_maskz_loadu_ps, _mm512_or_si512,
        _mm512_set1_epi32, _mm512_setzero_ps, _mm512_slli_epi32, _mm512_storeu_ps,
        _mm512_storeu_si512,
    };

    /// `tile = a · b` over `pairs` packed pairs: 24 accumulators (12 rows × 2 vectors of 16
    /// columns), one broadcast of A's pair per row and two loads of B per pair.
    ///
    /// # Safety
    /// The CPU must have AVX-512F and AVX512-BF16; `a` must hold the words at
    /// `r·a_row_stride + p·a_pair_stride` for r < TILE_ROWS, p < pairs; `b` must point to
    /// `pairs · TILE_COLS` words and `tile` to `TILE_ROWS · TILE_COLS` floats.
    #[target_feature(enable = "avx512f,avx512bf16")]
    pub(super) unsafe fn tile(
        pairs: usize,
        a: *const u32,
        a_row_stride: usize,
        a_pair_stride: usize,
        b: *const u32,
        tile: *mut f32,
    ) {
        let mut acc: [[__m512; 2]; TILE_ROWS] = [[_mm512_setzero_ps(); 2]; TILE_ROWS];
        for p in 0..pairs {
            // SAFETY (whole loop body): p < pairs and r < TILE_ROWS keep every offset inside
            // the panels the caller guarantees; unaligned loads need no alignment. `__m512i`
            // and `__m512bh` are both 512 bits of plain data, so the transmutes only relabel.
            let b_words = b.add(p * TILE_COLS);
            let b_low: __m512bh = std::mem::transmute(_mm512_loadu_si512(b_words.cast()));
            let b_high: __m512bh = std::mem::transmute(_mm512_loadu_si512(b_words.add(16).cast()));
            let a_words = a.add(p * a_pair_stride);
            for (r, row) in acc.iter_mut().enumerate() {
                let a_pair: __m512bh =
                    std::mem::transmute(_mm512_set1_epi32(*a_words.add(r * a_row_stride) as i32));
                row[0] = _mm512_dpbf16_ps(row[0], a_pair, b_low);
                row[1] = _mm512_dpbf16_ps(row[1], a_pair, b_high);
            }
        }
        for (r, row) in acc.iter().enumerate() {
            // SAFETY: r < TILE_ROWS and 16 + 16 = TILE_COLS floats per row.
            _mm512_storeu_ps(tile.add(r * TILE_COLS), row[0]);
            _mm512_storeu_ps(tile.add(r * TILE_COLS + 16), row[1]);
        }
    }

    /// Writes (or adds) the `[rows, cols]` corner of `tile` at `out` with masked stores.
    ///
    /// # Safety
    /// As [`super::tile_product`]'s `out`; the CPU must have AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn store(
        tile: &[f32; TILE_ROWS * TILE_COLS],
        out: *mut f32,
        out_row_stride: isize,
        rows: usize,
        cols: usize,
        add: bool,
    ) {
        for r in 0..rows {
            for half in 0..2 {
                let c0 = half * 16;
                if c0 >= cols {
                    break;
                }
                let lanes = (cols - c0).min(16);
                let mask: u16 = if lanes == 16 {
                    u16::MAX
                } else {
                    (1 << lanes) - 1
                };
                // SAFETY: r < rows and c0 + lanes ≤ cols, inside the caller's block.
                let slot = out.offset(r as isize * out_row_stride + c0 as isize);
                let value = _mm512_loadu_ps(tile.as_ptr().add(r * TILE_COLS + c0));
                let value = if add {
                    _mm512_add_ps(_mm512_maskz_loadu_ps(mask, slot), value)
                } else {
                    value
                };
                _mm512_mask_storeu_ps(slot, mask, value);
            }
        }
    }

    /// Converts whole groups of 32 floats of `src` into `words` (two bf16 a word, round to
    /// nearest even); returns how many words it wrote (the caller does the rest).
    ///
    /// # Safety
    /// The CPU must have AVX-512F and AVX512-BF16.
    #[target_feature(enable = "avx512f,avx512bf16")]
    pub(super) unsafe fn convert_run(src: &[f32], words: &mut [u32]) -> usize {
        let groups = (src.len() / 32).min(words.len() / 16);
        for g in 0..groups {
            // SAFETY: g < groups keeps 32 floats of src and 16 words of words in bounds.
            let low = _mm512_loadu_ps(src.as_ptr().add(32 * g));
            let high = _mm512_loadu_ps(src.as_ptr().add(32 * g + 16));
            // Elements 0–15 of the result come from the second operand: memory order.
            let packed = _mm512_cvtne2ps_pbh(high, low);
            _mm512_storeu_si512(
                words.as_mut_ptr().add(16 * g).cast(),
                std::mem::transmute::<__m512bh, __m512i>(packed),
            );
        }
        16 * groups
    }

    /// `out[i] = pair(low[i], high[i])` over whole groups of 16; returns how many it wrote.
    ///
    /// # Safety
    /// The CPU must have AVX-512F and AVX512-BF16.
    #[target_feature(enable = "avx512f,avx512bf16")]
    pub(super) unsafe fn interleave(low: &[f32], high: &[f32], out: &mut [u32]) -> usize {
        let groups = low.len().min(high.len()).min(out.len()) / 16;
        for g in 0..groups {
            // SAFETY: g < groups keeps 16 elements of each slice in bounds.
            let l = _mm512_cvtneps_pbh(_mm512_loadu_ps(low.as_ptr().add(16 * g)));
            let h = _mm512_cvtneps_pbh(_mm512_loadu_ps(high.as_ptr().add(16 * g)));
            let l = _mm512_cvtepu16_epi32(std::mem::transmute::<__m256bh, __m256i>(l));
            let h = _mm512_slli_epi32::<16>(_mm512_cvtepu16_epi32(std::mem::transmute::<
                __m256bh,
                __m256i,
            >(h)));
            _mm512_storeu_si512(out.as_mut_ptr().add(16 * g).cast(), _mm512_or_si512(l, h));
        }
        16 * groups
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::matrix::{row_major, row_major_mut};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn rounding_is_to_nearest_even_and_keeps_specials() {
        assert_eq!(f32_to_bf16(1.0), 0x3F80);
        assert_eq!(bf16_to_f32(f32_to_bf16(1.0)), 1.0);
        // 1 + 2⁻⁸ lies halfway between 1 and 1 + 2⁻⁷: ties go to the even mantissa (1).
        assert_eq!(f32_to_bf16(1.0 + 1.0 / 256.0), 0x3F80);
        // 1 + 3·2⁻⁸ lies halfway between 1 + 2⁻⁷ and 1 + 2⁻⁶: ties go up to the even one.
        assert_eq!(f32_to_bf16(1.0 + 3.0 / 256.0), 0x3F82);
        // Just above a tie rounds up.
        assert_eq!(f32_to_bf16(f32::from_bits(0x3F80_8001)), 0x3F81);
        assert_eq!(bf16_to_f32(f32_to_bf16(f32::INFINITY)), f32::INFINITY);
        assert_eq!(bf16_to_f32(f32_to_bf16(-f32::INFINITY)), -f32::INFINITY);
        assert!(bf16_to_f32(f32_to_bf16(f32::NAN)).is_nan());
        // The largest finite f32 rounds to +∞, as in PyTorch.
        assert_eq!(bf16_to_f32(f32_to_bf16(f32::MAX)), f32::INFINITY);
        // Rounding error at most half a bf16 ulp: 2⁻⁸ of the value's power of two, so at most
        // 2⁻⁸ relative.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..10_000 {
            let x: f32 = rng.random_range(-1e4..1e4);
            let error = (bf16_to_f32(f32_to_bf16(x)) - x).abs();
            assert!(error <= x.abs() / 256.0, "{x}: error {error}");
        }
    }

    fn random(rng: &mut ChaCha8Rng, len: usize) -> Vec<f32> {
        (0..len).map(|_| rng.random_range(-2.0..2.0)).collect()
    }

    /// `lhs · rhs` in f64 over the bf16-rounded operands, and Σ|a||b| per output (the scale
    /// an f32 sum's rounding error is relative to).
    fn exact_product(lhs: MatRef<'_, f32>, rhs: MatRef<'_, f32>) -> (Vec<f64>, Vec<f64>) {
        let (m, k, n) = (lhs.nrows(), lhs.ncols(), rhs.ncols());
        let round = |x: f32| f64::from(bf16_to_f32(f32_to_bf16(x)));
        let mut exact = vec![0.0; m * n];
        let mut scale = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                for l in 0..k {
                    let product = round(lhs[(i, l)]) * round(rhs[(l, j)]);
                    exact[i * n + j] += product;
                    scale[i * n + j] += product.abs();
                }
            }
        }
        (exact, scale)
    }

    /// Every kernel this CPU has against the exact product of the rounded operands, over
    /// shapes with partial tiles, odd k, several k blocks, transposed views and accumulation.
    #[test]
    fn kernels_equal_the_exact_product_of_rounded_operands() {
        let mut kernels = vec![Bf16Kernel::Portable];
        match native_kernel() {
            Some(kernel) => kernels.push(kernel),
            None => eprintln!("skipped the AVX512-BF16 kernel: this CPU has no bf16 instructions"),
        }
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for &(m, k, n) in &[
            (1, 1, 1),
            (13, 7, 33),
            (12, 256, 32),
            (37, 301, 70),
            (5, 600, 3),
        ] {
            let a = random(&mut rng, m * k);
            let b_transposed = random(&mut rng, n * k);
            let initial = random(&mut rng, m * n);
            let lhs = row_major(&a, m, k);
            // B as the transpose of a row-major [n, k] (a layer's weight in the forward pass).
            let rhs = row_major(&b_transposed, n, k).transpose();
            let (exact, scale) = exact_product(lhs, rhs);
            for &kernel in &kernels {
                for accumulate in [false, true] {
                    let mut out = initial.clone();
                    gemm_bf16(row_major_mut(&mut out, m, n), lhs, rhs, accumulate, kernel);
                    for i in 0..m * n {
                        let expected = exact[i]
                            + if accumulate {
                                f64::from(initial[i])
                            } else {
                                0.0
                            };
                        let bound = 1e-6 * (scale[i] + f64::from(initial[i].abs())) + 1e-30;
                        let error = (f64::from(out[i]) - expected).abs();
                        assert!(
                            error <= bound,
                            "{kernel:?} [{m},{k},{n}] accumulate {accumulate} at {i}: \
                             {} vs {expected} (error {error:e}, bound {bound:e})",
                            out[i]
                        );
                    }
                }
            }
        }
    }

    /// The vector kernel and the scalar one agree to the last few f32 ulps on a layer-sized
    /// product (their sums run in the same order per output).
    #[test]
    fn vector_kernel_agrees_with_the_portable_one() {
        let Some(native) = native_kernel() else {
            eprintln!("skipped: this CPU has no bf16 instructions (AVX512-BF16)");
            return;
        };
        let (m, k, n) = (96, 512, 256);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let a = random(&mut rng, m * k);
        let b = random(&mut rng, k * n);
        let mut fast = vec![0.0; m * n];
        let mut reference = vec![0.0; m * n];
        let (lhs, rhs) = (row_major(&a, m, k), row_major(&b, k, n));
        gemm_bf16(row_major_mut(&mut fast, m, n), lhs, rhs, false, native);
        gemm_bf16(
            row_major_mut(&mut reference, m, n),
            lhs,
            rhs,
            false,
            Bf16Kernel::Portable,
        );
        let worst = fast
            .iter()
            .zip(&reference)
            .map(|(x, y)| (x - y).abs() / y.abs().max(1.0))
            .fold(0.0_f32, f32::max);
        assert!(worst < 1e-5, "largest relative difference {worst:e}");
    }

    #[test]
    fn empty_inner_dimension_gives_zeros_or_leaves_the_sum() {
        let mut out = vec![3.0_f32; 6];
        let empty: [f32; 0] = [];
        gemm_bf16(
            row_major_mut(&mut out, 2, 3),
            row_major(&empty, 2, 0),
            row_major(&empty, 0, 3),
            true,
            Bf16Kernel::Portable,
        );
        assert_eq!(out, vec![3.0; 6]);
        gemm_bf16(
            row_major_mut(&mut out, 2, 3),
            row_major(&empty, 2, 0),
            row_major(&empty, 0, 3),
            false,
            Bf16Kernel::Portable,
        );
        assert_eq!(out, vec![0.0; 6]);
    }
}
