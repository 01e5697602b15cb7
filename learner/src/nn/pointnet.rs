//! PointNet encoder (Qi et al., CVPR 2017): the point-cloud feature extractor of the paper's
//! "w/o MLP" variant (§IV-B, issue 18), Cartesian points in place of PPL's polar ranges.
//!
//! One MLP, shared by every point, maps a point's coordinates to a feature vector; a max pool
//! over the points makes the result independent of their order; a head MLP maps the pooled
//! features to the latent. Backward: the head's gradient at each pooled feature goes to the
//! point that held the maximum (the first such point on ties), and from there through the
//! shared MLP, whose parameter gradients sum over every point of every sample.

use super::{mlp_backward, BackwardScratch};
use common::nn::{MlpShape, MlpWorkspace, Scalar};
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

    /// Forward pass over `batch` samples, keeping what [`pointnet_backward`] needs in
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

/// Scratch of one PointNet backward pass.
#[derive(Debug, Clone, Default)]
pub struct PointNetScratch<T> {
    mlp: BackwardScratch<T>,
    pooled_grad: Vec<T>,
    feature_grad: Vec<T>,
}

/// Backward of [`PointNetShape::forward`]: `output_grad` is `∂L/∂output` `[batch, out]`;
/// parameter gradients are accumulated into `parameter_grad` (the parameters' layout). The
/// input is data (scans), so no input gradient is formed.
///
/// # Panics
/// If a slice has the wrong length or `workspace` holds another batch (a programming error).
pub fn pointnet_backward<T: Scalar>(
    shape: &PointNetShape,
    parameters: &[T],
    input: &[T],
    workspace: &PointNetWorkspace<T>,
    output_grad: &[T],
    parameter_grad: &mut [T],
    scratch: &mut PointNetScratch<T>,
) {
    assert_eq!(
        parameter_grad.len(),
        shape.parameter_count(),
        "parameter gradient length"
    );
    let split = shape.point_mlp.parameter_count();
    let (point_parameters, head_parameters) = parameters.split_at(split);
    let (point_grad, head_grad) = parameter_grad.split_at_mut(split);
    let width = shape.point_mlp.output_dim();
    let batch = workspace.pooled.len() / width;
    scratch.pooled_grad.clear();
    scratch.pooled_grad.resize(batch * width, T::ZERO);
    mlp_backward(
        &shape.head,
        head_parameters,
        &workspace.pooled,
        &workspace.head,
        output_grad,
        head_grad,
        Some(scratch.pooled_grad.as_mut_slice()),
        &mut scratch.mlp,
    );
    scratch.feature_grad.clear();
    scratch
        .feature_grad
        .resize(batch * shape.points * width, T::ZERO);
    for sample in 0..batch {
        for feature in 0..width {
            let index = sample * width + feature;
            let point = workspace.argmax[index];
            scratch.feature_grad[(sample * shape.points + point) * width + feature] =
                scratch.pooled_grad[index];
        }
    }
    mlp_backward(
        &shape.point_mlp,
        point_parameters,
        input,
        &workspace.point,
        &scratch.feature_grad,
        point_grad,
        None,
        &mut scratch.mlp,
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::gradient_check::assert_gradient;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn shape() -> PointNetShape {
        PointNetShape::new(6, 3, &[5], 7, &[4], 2)
    }

    /// L = Σ c ⊙ PointNet(x), a linear read-out with random coefficients.
    fn loss(parameters: &[f64], input: &[f64], batch: usize, coefficients: &[f64]) -> f64 {
        let mut workspace = PointNetWorkspace::default();
        let output = shape().forward(parameters, input, batch, &mut workspace);
        output.iter().zip(coefficients).map(|(y, c)| y * c).sum()
    }

    #[test]
    fn pointnet_gradients_match_finite_differences() {
        let shape = shape();
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let mut parameters = vec![0.0f64; shape.parameter_count()];
        shape.initialize(&mut parameters, &mut rng);
        let batch = 3;
        let input: Vec<f64> = (0..batch * shape.input_dim())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let coefficients: Vec<f64> = (0..batch * shape.output_dim())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let mut workspace = PointNetWorkspace::default();
        shape.forward(&parameters, &input, batch, &mut workspace);
        let mut scratch = PointNetScratch::default();
        let mut backward = |gradient: &mut [f64]| {
            pointnet_backward(
                &shape,
                &parameters,
                &input,
                &workspace,
                &coefficients,
                gradient,
                &mut scratch,
            )
        };
        let mut gradient = vec![0.0; shape.parameter_count()];
        backward(&mut gradient);
        // Gradients accumulate: a second backward pass doubles them.
        let mut twice = gradient.clone();
        backward(&mut twice);
        for (a, b) in gradient.iter().zip(&twice) {
            assert!((2.0 * a - b).abs() < 1e-12);
        }
        // More than one point won a pooled feature somewhere: the scatter is exercised, not
        // only point 0; and most parameters get a gradient.
        assert!(workspace.argmax.iter().any(|&point| point > 0));
        let nonzero = gradient.iter().filter(|g| g.abs() > 1e-9).count();
        assert!(
            nonzero > gradient.len() / 2,
            "{nonzero} of {}",
            gradient.len()
        );
        assert_gradient("parameter", &mut parameters, &gradient, |p| {
            loss(p, &input, batch, &coefficients)
        });
    }

    #[test]
    fn the_output_does_not_depend_on_the_order_of_the_points() {
        let shape = shape();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut parameters = vec![0.0f32; shape.parameter_count()];
        shape.initialize(&mut parameters, &mut rng);
        let input: Vec<f32> = (0..shape.input_dim())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let mut reversed = Vec::with_capacity(input.len());
        for point in input.chunks_exact(3).rev() {
            reversed.extend_from_slice(point);
        }
        let mut workspace = PointNetWorkspace::default();
        let forward = shape
            .forward(&parameters, &input, 1, &mut workspace)
            .to_vec();
        let backward = shape
            .forward(&parameters, &reversed, 1, &mut workspace)
            .to_vec();
        // The same rows in another order (a GEMM may round a row differently by position).
        for (a, b) in forward.iter().zip(&backward) {
            assert!((a - b).abs() < 1e-6, "{forward:?} against {backward:?}");
        }
        // And it does depend on the points: moving them changes it.
        let moved: Vec<f32> = input.iter().map(|x| x + 0.3).collect();
        let changed = shape.forward(&parameters, &moved, 1, &mut workspace);
        assert!(forward
            .iter()
            .zip(changed)
            .any(|(a, b)| (a - b).abs() > 1e-4));
    }
}
