//! Back-propagation through the PointNet encoder of [`common::nn::PointNetShape`] (the
//! paper's "w/o MLP" variant, §IV-B): the head's gradient at each pooled feature goes to the
//! point that held the maximum (the first such point on ties), and from there through the
//! shared MLP, whose parameter gradients sum over those points of every sample.

use super::{mlp_backward, BackwardScratch};
use common::nn::{MlpWorkspace, PointNetShape, PointNetWorkspace, Scalar};

/// Scratch of one PointNet backward pass.
#[derive(Debug, Clone, Default)]
pub struct PointNetScratch<T> {
    mlp: BackwardScratch<T>,
    pooled_grad: Vec<T>,
    /// The rows (sample · points + point) that hold a pooled maximum, in first-seen order.
    winners: Vec<usize>,
    /// Per point of the sample being gathered, its index in `winners` (`usize::MAX` for
    /// none); reset after each sample at its winners only.
    winner_index: Vec<usize>,
    winner_input: Vec<T>,
    winner_grad: Vec<T>,
    /// The shared MLP's activations at the winning points, recomputed.
    winner_caches: MlpWorkspace<T>,
}

/// Backward of [`PointNetShape::forward`]: `output_grad` is `∂L/∂output` `[batch, out]`;
/// parameter gradients are accumulated into `parameter_grad` (the parameters' layout). The
/// input is data (scans), so no input gradient is formed.
///
/// The max pool passes each pooled feature's gradient to one point, so at most
/// `feature_dim` of a sample's points have a gradient; the shared MLP is back-propagated at
/// those rows alone (the others would add exact zeros), its activations there recomputed
/// (the forward pass keeps none). With 720 points and 64 features that is under a tenth of
/// the rows.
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
    let point_mlp = shape.point_mlp();
    let split = point_mlp.parameter_count();
    let (point_parameters, head_parameters) = parameters.split_at(split);
    let (point_grad, head_grad) = parameter_grad.split_at_mut(split);
    let width = point_mlp.output_dim();
    let point_dim = point_mlp.input_dim();
    let batch = workspace.batch();
    let points = shape.points();
    assert_eq!(input.len(), batch * points * point_dim, "input length");
    scratch.pooled_grad.clear();
    scratch.pooled_grad.resize(batch * width, T::ZERO);
    mlp_backward(
        shape.head(),
        head_parameters,
        workspace.pooled(),
        workspace.head(),
        output_grad,
        head_grad,
        Some(scratch.pooled_grad.as_mut_slice()),
        &mut scratch.mlp,
    );
    // The winning rows, each once, and their features' gradients.
    scratch.winners.clear();
    scratch.winner_index.clear();
    scratch.winner_index.resize(points, usize::MAX);
    scratch.winner_grad.clear();
    for sample in 0..batch {
        let first_winner = scratch.winners.len();
        for feature in 0..width {
            let index = sample * width + feature;
            let point = workspace.argmax()[index] as usize;
            if scratch.winner_index[point] == usize::MAX {
                scratch.winner_index[point] = scratch.winners.len();
                scratch.winners.push(sample * points + point);
                scratch
                    .winner_grad
                    .resize(scratch.winner_grad.len() + width, T::ZERO);
            }
            scratch.winner_grad[scratch.winner_index[point] * width + feature] =
                scratch.pooled_grad[index];
        }
        for &row in &scratch.winners[first_winner..] {
            scratch.winner_index[row - sample * points] = usize::MAX;
        }
    }
    scratch.winner_input.clear();
    for &row in &scratch.winners {
        scratch
            .winner_input
            .extend_from_slice(&input[row * point_dim..(row + 1) * point_dim]);
    }
    point_mlp.forward(
        point_parameters,
        &scratch.winner_input,
        scratch.winners.len(),
        &mut scratch.winner_caches,
    );
    mlp_backward(
        point_mlp,
        point_parameters,
        &scratch.winner_input,
        &scratch.winner_caches,
        &scratch.winner_grad,
        point_grad,
        None,
        &mut scratch.mlp,
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::gradient_check::assert_gradient;
    use rand::{Rng, SeedableRng};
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
        assert!(workspace.argmax().iter().any(|&point| point > 0));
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
