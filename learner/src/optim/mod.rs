//! Optimisation: Adam with explicit state, and global gradient-norm clipping.

mod adam;
mod clip;

pub use adam::{Adam, AdamState};
pub use clip::clip_gradient_norm;
