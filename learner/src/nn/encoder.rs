//! Back-propagation through a network of either kind of [`EncoderShape`] (the scan encoders
//! may be PointNets, the paper's "w/o MLP").

use super::{mlp_backward, pointnet_backward, BackwardScratch, PointNetScratch};
use common::nn::{EncoderShape, EncoderWorkspace, Scalar};

/// Backward of [`EncoderShape::forward`] over data input (no input gradient):
/// `output_grad` is `∂L/∂output` `[batch, out]`; parameter gradients are accumulated into
/// `parameter_grad`. An MLP uses `scratch`, a PointNet `point_net_scratch`.
///
/// # Panics
/// If a slice has the wrong length (a programming error).
#[allow(clippy::too_many_arguments)]
pub fn encoder_backward<T: Scalar>(
    shape: &EncoderShape,
    parameters: &[T],
    input: &[T],
    workspace: &EncoderWorkspace<T>,
    output_grad: &[T],
    parameter_grad: &mut [T],
    scratch: &mut BackwardScratch<T>,
    point_net_scratch: &mut PointNetScratch<T>,
) {
    match shape {
        EncoderShape::Mlp(mlp) => mlp_backward(
            mlp,
            parameters,
            input,
            workspace.mlp(),
            output_grad,
            parameter_grad,
            None,
            scratch,
        ),
        EncoderShape::PointNet(point_net) => pointnet_backward(
            point_net,
            parameters,
            input,
            workspace.point_net(),
            output_grad,
            parameter_grad,
            point_net_scratch,
        ),
    }
}
