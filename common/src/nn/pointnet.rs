//! PointNet encoder (Qi et al., CVPR 2017): the point-cloud feature extractor of the paper's
//! "w/o MLP" variant (§IV-B), Cartesian points in place of PPL's polar ranges.
//!
//! One MLP, shared by every point, maps a point's coordinates to a feature vector; a max pool
//! over the points makes the result independent of their order; a head MLP maps the pooled
//! features to the latent. The forward pass lives here, beside the MLP's, because the
//! diagnostics compute the terrain latent z_l outside the learner; the learner adds the
//! backward pass.

use super::{MlpShape, MlpWorkspace, Scalar};
use rand::Rng;

/// Widths of a PointNet encoder. Its parameters are the shared point MLP's, then the head's,
/// each in [`MlpShape`]'s flat layout.
#[derive(Debug, Clone, PartialEq)]
pub struct PointNetShape {
    points: usize,
    point_mlp: MlpShape,
    head: MlpShape,
}

impl PointNetShape {
    /// `points` points of `point_dim` coordinates each (input `[batch, points · point_dim]`,
    /// point after point); the shared MLP `point_dim → point_hidden → feature_dim` (ELU on
    /// its hidden layers, its output linear), the max pool, and the head
    /// `feature_dim → head_hidden → output_dim`.
    ///
    /// # Panics
    /// With no points or 2³¹ or more (a programming error: the pool needs one and counts
    /// them in 32 bits).
    pub fn new(
        points: usize,
        point_dim: usize,
        point_hidden: &[usize],
        feature_dim: usize,
        head_hidden: &[usize],
        output_dim: usize,
    ) -> Self {
        assert!(points > 0, "a PointNet pools over at least one point");
        // The pool keeps point indices as u32, its AVX2 path as i32.
        assert!(
            points <= i32::MAX as usize,
            "a PointNet pools over fewer than 2³¹ points"
        );
        Self {
            points,
            point_mlp: MlpShape::new(point_dim, point_hidden, feature_dim),
            head: MlpShape::new(feature_dim, head_hidden, output_dim),
        }
    }

    /// Points per sample.
    pub fn points(&self) -> usize {
        self.points
    }

    /// The MLP shared by every point, `point_dim → point_hidden → feature_dim`.
    pub fn point_mlp(&self) -> &MlpShape {
        &self.point_mlp
    }

    /// The MLP on the pooled features, `feature_dim → head_hidden → output_dim`.
    pub fn head(&self) -> &MlpShape {
        &self.head
    }

    /// The widest layer of either MLP (what a backward pass's scratch must hold).
    pub fn max_width(&self) -> usize {
        self.point_mlp.max_width().max(self.head.max_width())
    }

    /// Input width of one sample: points × coordinates.
    pub fn input_dim(&self) -> usize {
        self.points * self.point_mlp.input_dim()
    }

    /// Output width (the latent).
    pub fn output_dim(&self) -> usize {
        self.head.output_dim()
    }

    /// Number of parameters: the shared MLP's and the head's.
    pub fn parameter_count(&self) -> usize {
        self.point_mlp.parameter_count() + self.head.parameter_count()
    }

    /// Multiply-accumulates of one sample's forward pass (the shared MLP runs once per point:
    /// what makes this encoder dearer than PPL's MLP over one range per ray, Fig. 5B).
    pub fn forward_macs(&self) -> usize {
        self.points * self.point_mlp.forward_macs() + self.head.forward_macs()
    }

    /// Draws initial parameters as [`MlpShape::initialize`] does, for both MLPs.
    pub fn initialize<T: Scalar, R: Rng + ?Sized>(&self, parameters: &mut [T], rng: &mut R) {
        let (point, head) = parameters.split_at_mut(self.point_mlp.parameter_count());
        self.point_mlp.initialize(point, rng);
        self.head.initialize(head, rng);
    }

    /// Forward pass over `batch` samples, keeping what back-propagation needs in
    /// `workspace`; returns the output `[batch, output_dim]`.
    ///
    /// The shared MLP runs over a few samples' points at a time ([`POOL_BLOCK_ROWS`] rows),
    /// each block pooled while it is in cache; its per-point activations are not kept. The
    /// backward pass needs them only at the points that won a pooled feature, and
    /// recomputes them there.
    ///
    /// # Panics
    /// If `parameters` or `input` have the wrong length (a programming error).
    pub fn forward<'w, T: Scalar>(
        &self,
        parameters: &[T],
        input: &[T],
        batch: usize,
        workspace: &'w mut PointNetWorkspace<T>,
    ) -> &'w [T] {
        assert_eq!(
            parameters.len(),
            self.parameter_count(),
            "parameter slice length"
        );
        assert_eq!(input.len(), batch * self.input_dim(), "input length");
        let (point_parameters, head_parameters) =
            parameters.split_at(self.point_mlp.parameter_count());
        let width = self.point_mlp.output_dim();
        workspace.pooled.clear();
        workspace.pooled.resize(batch * width, T::ZERO);
        workspace.argmax.clear();
        workspace.argmax.resize(batch * width, 0);
        let block = (POOL_BLOCK_ROWS / self.points).max(1);
        let sample_input = self.input_dim();
        let mut first = 0;
        while first < batch {
            let samples = block.min(batch - first);
            let features = self.point_mlp.forward(
                point_parameters,
                &input[first * sample_input..(first + samples) * sample_input],
                samples * self.points,
                &mut workspace.point,
            );
            for (offset, sample_features) in features.chunks_exact(self.points * width).enumerate()
            {
                let sample = first + offset;
                let pooled = &mut workspace.pooled[sample * width..(sample + 1) * width];
                let argmax = &mut workspace.argmax[sample * width..(sample + 1) * width];
                max_pool(sample_features, pooled, argmax);
            }
            first += samples;
        }
        workspace.batch = batch;
        self.head.forward(
            head_parameters,
            &workspace.pooled,
            batch,
            &mut workspace.head,
        )
    }
}

/// Rows of the shared MLP's block in [`PointNetShape::forward`]: a few samples' points, so
/// that a block's activations (rows × the MLP's widths) stay in the core's caches between
/// the MLP and the pool.
pub const POOL_BLOCK_ROWS: usize = 1024;

/// Max pool of one sample's per-point features `[points, width]` into `pooled` `[width]`,
/// with the first point holding each maximum in `argmax` (a NaN past the first point never
/// wins).
///
/// `f32` runs it [`POOL_LANES`] features at a time in AVX2 registers where the CPU has them
/// (each group's maxima and winners held over all the points as branch-free selects); the
/// rest one feature after another. Scalar, over rows that had left the cache, this loop was
/// a quarter of a w/o MLP update.
pub fn max_pool<T: Scalar>(features: &[T], pooled: &mut [T], argmax: &mut [u32]) {
    T::max_pool(features, pooled, argmax);
}

/// Features the AVX2 pool of [`max_pool`] holds in registers together.
pub const POOL_LANES: usize = 32;

/// The features' width, checking that the buffers of [`max_pool`] fit one another.
///
/// # Panics
/// If they do not (a programming error).
fn pool_width<T>(features: &[T], pooled: &[T], argmax: &[u32]) -> usize {
    let width = pooled.len();
    assert_eq!(argmax.len(), width, "argmax length");
    assert!(
        width > 0 && features.len().is_multiple_of(width) && !features.is_empty(),
        "features are whole rows of at least one point"
    );
    width
}

/// [`max_pool`] for any [`Scalar`] (f64, and f32 on a CPU without AVX2): one feature after
/// another from `first` on, every feature with `first = 0`; the AVX2 pool takes the
/// features past its last whole group of [`POOL_LANES`] here.
fn max_pool_from<T: Scalar>(features: &[T], first: usize, pooled: &mut [T], argmax: &mut [u32]) {
    let width = pool_width(features, pooled, argmax);
    if first == width {
        return;
    }
    let (pooled, argmax) = (&mut pooled[first..], &mut argmax[first..]);
    pooled.copy_from_slice(&features[first..width]);
    argmax.fill(0);
    for (point, row) in features.chunks_exact(width).enumerate().skip(1) {
        // A point index fits u32: `PointNetShape::new` bounds the points below 2³¹.
        let point = point as u32;
        for ((best, at), &value) in pooled.iter_mut().zip(argmax.iter_mut()).zip(&row[first..]) {
            let better = value > *best;
            *best = if better { value } else { *best };
            *at = if better { point } else { *at };
        }
    }
}

/// [`max_pool`] for any [`Scalar`], as the baseline target compiles it.
pub(crate) fn max_pool_portable<T: Scalar>(features: &[T], pooled: &mut [T], argmax: &mut [u32]) {
    max_pool_from(features, 0, pooled, argmax);
}

/// [`max_pool`] for f32: AVX2 intrinsics when the CPU has them (run-time detection; the
/// workspace builds for baseline x86-64), [`max_pool_portable`] otherwise.
pub(crate) fn max_pool_f32(features: &[f32], pooled: &mut [f32], argmax: &mut [u32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            #[allow(unsafe_code)]
            unsafe {
                return max_pool_avx2(features, pooled, argmax);
            }
        }
    }
    max_pool_portable(features, pooled, argmax);
}

/// [`max_pool_portable`] with each group of [`POOL_LANES`] features in eight AVX2 registers
/// (four of maxima, four of winners). The compiler, left to vectorise the portable loop,
/// kept the group on the stack and stored it through masks at every point.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(unsafe_code)]
fn max_pool_avx2(features: &[f32], pooled: &mut [f32], argmax: &mut [u32]) {
    use std::arch::x86_64::{
        __m256, _mm256_blendv_ps, _mm256_castps_si256, _mm256_castsi256_ps, _mm256_cmp_ps,
        _mm256_loadu_ps, _mm256_set1_epi32, _mm256_setzero_ps, _mm256_storeu_ps,
        _mm256_storeu_si256, _CMP_GT_OQ,
    };
    const VECTOR: usize = 8;
    const VECTORS: usize = 4;
    const _: () = assert!(POOL_LANES == VECTORS * VECTOR);
    let width = pool_width(features, pooled, argmax);
    let grouped = width - width % POOL_LANES;
    for first in (0..grouped).step_by(POOL_LANES) {
        #[target_feature(enable = "avx2")]
        #[inline]
        fn load(row: &[f32], first: usize) -> [__m256; VECTORS] {
            let group = &row[first..first + POOL_LANES];
            // SAFETY: each load reads 8 f32 inside `group` (POOL_LANES = 4 · 8 long).
            unsafe {
                [
                    _mm256_loadu_ps(group.as_ptr()),
                    _mm256_loadu_ps(group[VECTOR..].as_ptr()),
                    _mm256_loadu_ps(group[2 * VECTOR..].as_ptr()),
                    _mm256_loadu_ps(group[3 * VECTOR..].as_ptr()),
                ]
            }
        }
        let mut best = load(&features[..width], first);
        let mut at = [_mm256_setzero_ps(); VECTORS];
        for (point, row) in features.chunks_exact(width).enumerate().skip(1) {
            // A point index fits i32: `PointNetShape::new` bounds the points below 2³¹.
            let index = _mm256_castsi256_ps(_mm256_set1_epi32(point as i32));
            let values = load(row, first);
            for v in 0..VECTORS {
                // Ordered greater-than: false for NaN, so a NaN never replaces a maximum.
                let better = _mm256_cmp_ps::<_CMP_GT_OQ>(values[v], best[v]);
                best[v] = _mm256_blendv_ps(best[v], values[v], better);
                at[v] = _mm256_blendv_ps(at[v], index, better);
            }
        }
        for v in 0..VECTORS {
            let offset = first + v * VECTOR;
            let pooled_out = &mut pooled[offset..offset + VECTOR];
            let argmax_out = &mut argmax[offset..offset + VECTOR];
            // SAFETY: each store writes 8 values inside a slice of exactly 8.
            unsafe {
                _mm256_storeu_ps(pooled_out.as_mut_ptr(), best[v]);
                _mm256_storeu_si256(argmax_out.as_mut_ptr().cast(), _mm256_castps_si256(at[v]));
            }
        }
    }
    max_pool_from(features, grouped, pooled, argmax);
}

/// Caller-owned buffers of one PointNet forward pass: the shared MLP's block buffers, the
/// pooled features, which point each pooled feature came from, and the head's outputs.
#[derive(Debug, Clone, Default)]
pub struct PointNetWorkspace<T> {
    /// The shared MLP's buffers for one block of points (scratch, not kept for backward).
    point: MlpWorkspace<T>,
    pooled: Vec<T>,
    argmax: Vec<u32>,
    head: MlpWorkspace<T>,
    batch: usize,
}

impl<T> PointNetWorkspace<T> {
    /// Number of samples of the last forward pass.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// The pooled features of the last batch, `[batch, feature_dim]`.
    pub fn pooled(&self) -> &[T] {
        &self.pooled
    }

    /// For each pooled feature, the point that held its maximum (the first on ties).
    pub fn argmax(&self) -> &[u32] {
        &self.argmax
    }

    /// The head's caches of the last batch.
    pub fn head(&self) -> &MlpWorkspace<T> {
        &self.head
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// A batch over several blocks pools as each sample alone: 300 points make blocks of
    /// three samples, so a batch of 7 is blocks of 3, 3 and 1; 1100 points are more than a
    /// block. The pool is the plain maximum, the first point winning ties, in f64 and f32
    /// (the AVX2 pool where the CPU has it).
    #[test]
    fn blocked_forward_is_each_sample_alone() {
        fn check<T: Scalar>(points: usize, batch: usize, tolerance: f64) {
            let shape = PointNetShape::new(points, 3, &[5], 4, &[6], 2);
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let mut parameters = vec![T::ZERO; shape.parameter_count()];
            shape.initialize(&mut parameters, &mut rng);
            let mut input: Vec<T> = (0..batch * shape.input_dim())
                .map(|_| T::from_f64(rng.random_range(-1.0..1.0)))
                .collect();
            // Two equal, large points in sample 1: the first of them holds the maximum.
            let (early, late) = (7, points - 20);
            let sample = shape.input_dim();
            for k in 0..3 {
                input[sample + early * 3 + k] = T::from_f64(5.0 + k as f64);
                input[sample + late * 3 + k] = T::from_f64(5.0 + k as f64);
            }
            let mut workspace = PointNetWorkspace::default();
            let together = shape
                .forward(&parameters, &input, batch, &mut workspace)
                .to_vec();
            let argmax = workspace.argmax().to_vec();
            let close = |a: T, b: T| (a.to_f64() - b.to_f64()).abs() <= tolerance;
            let mut alone = PointNetWorkspace::default();
            for i in 0..batch {
                let one = shape
                    .forward(
                        &parameters,
                        &input[i * sample..(i + 1) * sample],
                        1,
                        &mut alone,
                    )
                    .to_vec();
                let pooled = &workspace.pooled()[i * 4..(i + 1) * 4];
                assert!(alone
                    .pooled()
                    .iter()
                    .zip(pooled)
                    .all(|(&a, &b)| close(a, b)));
                assert_eq!(alone.argmax(), &argmax[i * 4..(i + 1) * 4], "sample {i}");
                let output = &together[i * 2..(i + 1) * 2];
                assert!(
                    one.iter().zip(output).all(|(&a, &b)| close(a, b)),
                    "sample {i}"
                );
            }
            // Sample 1's pool against a plain loop over the shared MLP's outputs.
            let point_parameters = &parameters[..shape.point_mlp().parameter_count()];
            let mut mlp = MlpWorkspace::default();
            let features = shape
                .point_mlp()
                .forward(
                    point_parameters,
                    &input[sample..2 * sample],
                    points,
                    &mut mlp,
                )
                .to_vec();
            for feature in 0..4 {
                let column: Vec<T> = features.iter().skip(feature).step_by(4).copied().collect();
                let mut first = 0;
                for (point, &value) in column.iter().enumerate() {
                    if value > column[first] {
                        first = point;
                    }
                }
                assert!(close(workspace.pooled()[4 + feature], column[first]));
                assert_eq!(argmax[4 + feature] as usize, first, "feature {feature}");
            }
            let winners = &argmax[4..8];
            assert!(
                winners.contains(&7) && !winners.contains(&(late as u32)),
                "the tie goes to the first point: {winners:?}"
            );
        }
        check::<f64>(300, 7, 1e-12);
        check::<f32>(300, 7, 1e-5);
        check::<f64>(1100, 3, 1e-12);
    }

    /// The grouped pool (f32 in the CPU's vector unit, f64 portable) against a plain loop:
    /// a width with a whole group and a remainder, ties to the first point, NaN never wins.
    #[test]
    fn max_pool_is_the_first_maximum_of_every_feature() {
        fn check<T: Scalar>(features: &[T], width: usize) {
            let mut pooled = vec![T::ZERO; width];
            let mut argmax = vec![u32::MAX; width];
            max_pool(features, &mut pooled, &mut argmax);
            for feature in 0..width {
                let mut best = features[feature];
                let mut at = 0;
                for (point, row) in features.chunks_exact(width).enumerate() {
                    if row[feature] > best {
                        best = row[feature];
                        at = point;
                    }
                }
                assert_eq!(argmax[feature] as usize, at, "feature {feature}");
                assert!(pooled[feature] == best, "feature {feature}");
            }
        }
        let width = 2 * POOL_LANES + 5;
        let points = 300;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut features: Vec<f64> = (0..points * width)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        for feature in 0..width {
            // Every feature's maximum twice, at points 40 and 200 (the first must win) ...
            features[40 * width + feature] = 2.0;
            features[200 * width + feature] = 2.0;
        }
        // ... and a NaN later, which must not.
        features[250 * width + 3] = f64::NAN;
        features[250 * width + POOL_LANES + 1] = f64::NAN;
        features[250 * width + 2 * POOL_LANES + 2] = f64::NAN;
        check(&features, width);
        let single: Vec<f32> = features.iter().map(|&v| v as f32).collect();
        check(&single, width);
        let mut pooled = vec![0.0f32; width];
        let mut argmax = vec![0u32; width];
        max_pool(&single, &mut pooled, &mut argmax);
        assert!(argmax.iter().all(|&at| at == 40), "{argmax:?}");
        // The portable f32 loop, which a CPU with AVX2 never runs, against the dispatched one.
        let mut portable = vec![0.0f32; width];
        let mut portable_argmax = vec![0u32; width];
        max_pool_portable(&single, &mut portable, &mut portable_argmax);
        assert_eq!(portable, pooled);
        assert_eq!(portable_argmax, argmax);
    }
}
