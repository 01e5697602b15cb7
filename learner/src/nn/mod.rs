//! Back-propagation through the dense/ELU stacks of [`common::nn`].
//!
//! The forward pass is `common`'s ([`common::nn::MlpShape::forward`] keeps every layer's
//! output in its workspace); this module adds the backward pass and the gradient buffers.

mod backward;

pub use backward::{dense_backward, mlp_backward, BackwardScratch};
