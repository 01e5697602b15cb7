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
    /// With no points (a programming error: the pool needs one).
    pub fn new(
        points: usize,
        point_dim: usize,
        point_hidden: &[usize],
        feature_dim: usize,
        head_hidden: &[usize],
        output_dim: usize,
    ) -> Self {
        assert!(points > 0, "a PointNet pools over at least one point");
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
        let features = self.point_mlp.forward(
            point_parameters,
            input,
            batch * self.points,
            &mut workspace.point,
        );
        workspace.pooled.clear();
        workspace.pooled.resize(batch * width, T::ZERO);
        workspace.argmax.clear();
        workspace.argmax.resize(batch * width, 0);
        let sample_len = self.points * width;
        for sample in 0..batch {
            let sample_features = &features[sample * sample_len..(sample + 1) * sample_len];
            let pooled = &mut workspace.pooled[sample * width..(sample + 1) * width];
            let argmax = &mut workspace.argmax[sample * width..(sample + 1) * width];
            pooled.copy_from_slice(&sample_features[..width]);
            for (point, row) in sample_features.chunks_exact(width).enumerate().skip(1) {
                for feature in 0..width {
                    if row[feature] > pooled[feature] {
                        pooled[feature] = row[feature];
                        argmax[feature] = point;
                    }
                }
            }
        }
        self.head.forward(
            head_parameters,
            &workspace.pooled,
            batch,
            &mut workspace.head,
        )
    }
}

/// Caller-owned buffers of one PointNet forward pass: the shared MLP's per-point outputs, the
/// pooled features, which point each pooled feature came from, and the head's outputs.
#[derive(Debug, Clone, Default)]
pub struct PointNetWorkspace<T> {
    point: MlpWorkspace<T>,
    pooled: Vec<T>,
    argmax: Vec<usize>,
    head: MlpWorkspace<T>,
}

impl<T> PointNetWorkspace<T> {
    /// The shared MLP's caches of the last batch, `[batch · points, …]`.
    pub fn point(&self) -> &MlpWorkspace<T> {
        &self.point
    }

    /// The pooled features of the last batch, `[batch, feature_dim]`.
    pub fn pooled(&self) -> &[T] {
        &self.pooled
    }

    /// For each pooled feature, the point that held its maximum (the first on ties).
    pub fn argmax(&self) -> &[usize] {
        &self.argmax
    }

    /// The head's caches of the last batch.
    pub fn head(&self) -> &MlpWorkspace<T> {
        &self.head
    }
}
