//! Back-propagation through the dense/ELU stacks of [`common::nn`], and the encoders only the
//! learner runs (the privileged terrain encoders of the paper's variants, issue 18).
//!
//! The MLP forward pass is `common`'s ([`common::nn::MlpShape::forward`] keeps every layer's
//! output in its workspace); this module adds the backward pass and the gradient buffers.
//! [`pointnet_backward`] back-propagates the "w/o MLP" variant's point-cloud encoder
//! ([`common::nn::PointNetShape`]) and [`cnn_backward`] the DIS variant's depth-image CNN
//! ([`common::nn::CnnShape`]), through [`conv2d_backward`].

mod backward;
mod cnn;
mod conv;
mod encoder;
mod pointnet;

pub use backward::{dense_backward, mlp_backward, BackwardScratch};
pub use cnn::{cnn_backward, CnnScratch};
pub use conv::{conv2d_backward, ConvScratch};
pub use encoder::{encoder_backward, EncoderScratch};
pub use pointnet::{pointnet_backward, PointNetScratch};

/// The finite-difference check every layer's backward pass is held to (SPEC §4).
#[cfg(test)]
pub(crate) mod gradient_check {
    /// Asserts that `analytic` is the gradient of `loss` at `values`: each entry against the
    /// central difference with step 1e-6, to 1e-6 relative (f64). `what` names the values in
    /// a failure. `values` is restored afterwards.
    pub(crate) fn assert_gradient(
        what: &str,
        values: &mut [f64],
        analytic: &[f64],
        mut loss: impl FnMut(&[f64]) -> f64,
    ) {
        assert_eq!(values.len(), analytic.len(), "{what}: gradient length");
        let h = 1e-6;
        for i in 0..values.len() {
            let saved = values[i];
            values[i] = saved + h;
            let plus = loss(values);
            values[i] = saved - h;
            let minus = loss(values);
            values[i] = saved;
            let numeric = (plus - minus) / (2.0 * h);
            assert!(
                (numeric - analytic[i]).abs() < 1e-6 * (1.0 + numeric.abs()),
                "{what} {i}: numeric {numeric}, analytic {}",
                analytic[i]
            );
        }
    }
}
