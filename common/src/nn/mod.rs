//! Network inference on faer: dense layers with ELU, MLPs, the PointNet of the "w/o MLP"
//! variant and the CNN of the DIS variant, the PPL networks of SPEC §4, the actor's Gaussian, and the safetensors weights
//! format.
//!
//! Everything here is generic over [`Scalar`] (`f32` to run, `f64` for gradient checks) and
//! allocation-free once its caller-owned workspace has seen the batch size; the learner adds
//! back-propagation on top of the same layouts.

pub mod bf16;
mod cnn;
mod contract;
mod conv;
mod encoder;
pub mod f32_avx2;
mod gaussian;
pub mod matrix;
mod mlp;
mod networks;
mod normalizer;
mod pointnet;
mod scalar;
mod weights;

pub use cnn::{CnnShape, CnnWorkspace, CNN_KERNEL};
pub use contract::{
    PolicyContract, PolicyProvenance, OBSERVATION_LAYOUT_KEY, OBSERVATION_LAYOUT_VERSION,
};
pub use conv::{conv2d_forward, Conv2dShape, ConvWorkspace};
pub use encoder::{EncoderShape, EncoderWorkspace};
pub use gaussian::{gaussian_entropy, gaussian_log_prob, sample_gaussian_actions, HALF_LN_TWO_PI};
pub use mlp::{dense_forward, elu, elu_derivative_from_output, Mlp, MlpShape, MlpWorkspace};
pub use networks::{
    assemble_actor_input, assemble_critic_input, assemble_decoder_input, cnn_fits, critic_input,
    point_net_fits, Network, PolicyNetworks, PolicyOutput, PolicyWorkspace, PplLayout, PplNetworks,
    TerrainLatentWorkspace, ABSENT_COLLISION_LOGIT, ACTOR_INPUT_ESTIMATE, POINT_DIM,
    POLAR_SCAN_DIMS,
};
pub use normalizer::{ProprioNormalizer, NORMALIZER_EPSILON};
pub use pointnet::{PointNetShape, PointNetWorkspace};
pub use scalar::Scalar;
pub use weights::{
    curriculum_in_weights, incarnation_in_weights, mirror_tables_json, tensor_checksum, Tensor,
    TensorFile, WeightsError, CONTENTS_POLICY, CONTENTS_PPL_NETWORKS, CURRICULUM_METADATA_KEY,
    INCARNATION_METADATA_KEY, LOG_STD_TENSOR, MIRROR_METADATA_KEY, SCAN_DIMS_METADATA_KEY,
    WEIGHTS_FORMAT, WEIGHTS_FORMAT_VERSION,
};
