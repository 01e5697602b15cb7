//! Back-propagation through a network of any kind of [`EncoderShape`] (the scan encoders
//! may be PointNets, the paper's "w/o MLP", or CNNs, its DIS).

use super::{
    cnn_backward, mlp_backward, pointnet_backward, BackwardScratch, CnnScratch, PointNetScratch,
};
use common::nn::{EncoderShape, EncoderWorkspace, Scalar};

/// Scratch of the encoders that are not MLPs; grows on demand.
#[derive(Debug, Clone, Default)]
pub struct EncoderScratch<T> {
    point_net: PointNetScratch<T>,
    cnn: CnnScratch<T>,
}

/// Backward of [`EncoderShape::forward`] over data input (no input gradient):
/// `output_grad` is `∂L/∂output` `[batch, out]`; parameter gradients are accumulated into
/// `parameter_grad`. An MLP uses `scratch`, a PointNet or a CNN `encoder_scratch`.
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
    encoder_scratch: &mut EncoderScratch<T>,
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
            &mut encoder_scratch.point_net,
        ),
        EncoderShape::Cnn(cnn) => cnn_backward(
            cnn,
            parameters,
            input,
            workspace.cnn(),
            output_grad,
            parameter_grad,
            &mut encoder_scratch.cnn,
        ),
    }
}
