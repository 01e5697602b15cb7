//! Network sizes (SPEC §4). Input and output widths are fixed by the layout
//! ([`crate::layout`]); the hidden widths are configurable.
//!
//! Two presets: [`NetworkConfig::paper`] (SPEC §4, the crawl-space preset
//! `config/crawl.toml`) and the default, sized for learning flat walking on two cores
//! (SPEC §9: Isaac Lab's Go2 flat task uses [128, 128, 128]). On two cores the update of the
//! paper's networks (6.1 MFLOP per sample) costs about twice the simulation of the sample, so
//! the learner would starve the worker; the flat preset's cost about a fifth of that.

use super::ConfigError;
use serde::{Deserialize, Serialize};

/// Widest hidden layer a configuration (or a weights file's metadata) may ask for.
pub const MAX_HIDDEN_WIDTH: usize = 8192;
/// Most hidden layers per network.
pub const MAX_HIDDEN_LAYERS: usize = 8;
/// Largest convolution stride a configuration may ask for.
pub const MAX_CNN_STRIDE: usize = 4;

/// Hidden-layer widths of every network; all use ELU. Defaults are the flat-walking preset;
/// the paper's sizes are [`NetworkConfig::paper`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    /// Proprioception encoder 210 → hidden → 29. Default [128, 64] (paper [256, 128]).
    pub proprio_encoder_hidden: Vec<usize>,
    /// Proprioception decoder 29 → hidden → 42. Default [64, 128].
    pub proprio_decoder_hidden: Vec<usize>,
    /// Ground encoder 720 → hidden → 187. Default [64] (paper [256, 128]).
    pub ground_encoder_hidden: Vec<usize>,
    /// Space encoder 720 → hidden → 90. Default [64] (paper [256, 128]).
    pub space_encoder_hidden: Vec<usize>,
    /// Feature encoder 277 → hidden → 20. Default [64] (paper [128]).
    pub feature_encoder_hidden: Vec<usize>,
    /// Actor 74 → hidden → 12. Default [128, 128, 128] (paper [512, 256, 128]).
    pub actor_hidden: Vec<usize>,
    /// Critic 350 → hidden → 1. Default [128, 128, 128] (paper [512, 256, 128]).
    pub critic_hidden: Vec<usize>,
    /// The ground and space encoders' kind. Default `"mlp"` (PPL, eq. 7); `"point_net"` is
    /// the paper's "w/o MLP" and takes `sim.privileged_view = "cartesian_point_cloud"`;
    /// `"cnn"` is its DIS and takes `sim.privileged_view = "depth_images"`.
    pub terrain_encoder: TerrainEncoder,
    /// A PointNet encoder's shared per-point MLP, 3 → hidden → [`Self::point_feature_dim`];
    /// unused by other encoders. Default [32] (paper preset [64]: the paper gives no widths,
    /// PointNet's first layers are 64 wide).
    pub point_mlp_hidden: Vec<usize>,
    /// A PointNet encoder's per-point feature width, max-pooled over the points, then the
    /// head `point_feature_dim → ground_encoder_hidden (space_encoder_hidden) → latent`.
    /// Default 64 (paper preset 128). Either preset's PointNet costs about 25× its MLP
    /// encoders per sample.
    pub point_feature_dim: usize,
    /// A CNN encoder's convolution channels, layer after layer (3 × 3 kernels, ELU, no
    /// padding), run over each camera's half image; unused by other encoders. Default
    /// [8, 16] (both presets: the paper calls DIS's CNN "simple" and gives no widths).
    pub cnn_channels: Vec<usize>,
    /// A CNN encoder's stride per convolution, as many as [`Self::cnn_channels`]. Default
    /// [1, 2]: an 8 × 16 half image becomes 6 × 14, then 2 × 6 positions, 192 features per
    /// camera for the head `4 · 192 → ground_encoder_hidden (space_encoder_hidden) → latent`.
    pub cnn_strides: Vec<usize>,
    /// Left–right canonicalization (issue 16): a state commanded to the robot's right
    /// (v_y < 0, [`crate::symmetry::is_right_half`]) is mirrored through the sagittal plane
    /// before the estimator and the actor, and the action mirrored back, so that
    /// π(a | s) = π(M a | M s) holds by construction and a right-side-first traversal is the
    /// mirror image of the learned left-side-first one. The learner trains on the
    /// canonicalized batch (`RolloutBatch::canonicalized`). Default `false`; needs the polar
    /// point cloud and excludes `ppo.symmetry_augmentation` and the mirror loss.
    pub mirror_canonicalization: bool,
}

/// What the ground and space encoders are (SPEC §8's variants).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TerrainEncoder {
    /// An MLP over the flattened scan half: PPL's, and w/o PCT's and the baseline's.
    #[default]
    Mlp,
    /// PointNet (Qi et al., 2017): a per-point MLP shared by the 720 points of a half, a max
    /// pool, a head MLP (the paper's "w/o MLP").
    PointNet,
    /// A small CNN shared by the four cameras' half images, then a head MLP over their
    /// features (the paper's DIS); takes `sim.privileged_view = "depth_images"`.
    Cnn,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            proprio_encoder_hidden: vec![128, 64],
            proprio_decoder_hidden: vec![64, 128],
            ground_encoder_hidden: vec![64],
            space_encoder_hidden: vec![64],
            feature_encoder_hidden: vec![64],
            actor_hidden: vec![128, 128, 128],
            critic_hidden: vec![128, 128, 128],
            terrain_encoder: TerrainEncoder::Mlp,
            point_mlp_hidden: vec![32],
            point_feature_dim: 64,
            cnn_channels: vec![8, 16],
            cnn_strides: vec![1, 2],
            mirror_canonicalization: false,
        }
    }
}

impl NetworkConfig {
    /// The sizes of SPEC §4 (the paper's PPL-Net, actor and critic): the crawl-space preset
    /// and the learner benchmark's graph.
    pub fn paper() -> Self {
        Self {
            proprio_encoder_hidden: vec![256, 128],
            proprio_decoder_hidden: vec![64, 128],
            ground_encoder_hidden: vec![256, 128],
            space_encoder_hidden: vec![256, 128],
            feature_encoder_hidden: vec![128],
            actor_hidden: vec![512, 256, 128],
            critic_hidden: vec![512, 256, 128],
            terrain_encoder: TerrainEncoder::Mlp,
            point_mlp_hidden: vec![64],
            point_feature_dim: 128,
            cnn_channels: vec![8, 16],
            cnn_strides: vec![1, 2],
            mirror_canonicalization: false,
        }
    }

    /// The same widths with the canonicalization flag of `other`: what a resumed run or a
    /// worker compares, since the flag changes how the networks are applied, not their
    /// parameters.
    pub fn same_widths(&self, other: &Self) -> bool {
        let mut theirs = other.clone();
        theirs.mirror_canonicalization = self.mirror_canonicalization;
        self == &theirs
    }

    /// The hidden lists by their config keys.
    fn hidden_by_key(&self) -> [(&'static str, &[usize]); 9] {
        [
            ("proprio_encoder_hidden", &self.proprio_encoder_hidden),
            ("proprio_decoder_hidden", &self.proprio_decoder_hidden),
            ("ground_encoder_hidden", &self.ground_encoder_hidden),
            ("space_encoder_hidden", &self.space_encoder_hidden),
            ("feature_encoder_hidden", &self.feature_encoder_hidden),
            ("actor_hidden", &self.actor_hidden),
            ("critic_hidden", &self.critic_hidden),
            ("point_mlp_hidden", &self.point_mlp_hidden),
            ("cnn_channels", &self.cnn_channels),
        ]
    }

    /// Checks every hidden list: at most [`MAX_HIDDEN_LAYERS`] layers of 1 to
    /// [`MAX_HIDDEN_WIDTH`] units, so that no configuration or weights file can ask for an
    /// allocation the machine cannot make.
    ///
    /// # Errors
    /// [`ConfigError::OutOfRange`] naming the key (`network.<key>`).
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (key, hidden) in self.hidden_by_key() {
            if hidden.len() > MAX_HIDDEN_LAYERS
                || hidden.iter().any(|&w| w == 0 || w > MAX_HIDDEN_WIDTH)
            {
                return Err(ConfigError::OutOfRange {
                    key: format!("network.{key}"),
                    reason: format!(
                        "at most {MAX_HIDDEN_LAYERS} layers of 1 to {MAX_HIDDEN_WIDTH} units \
                         (channels)"
                    ),
                });
            }
        }
        if self.point_feature_dim == 0 || self.point_feature_dim > MAX_HIDDEN_WIDTH {
            return Err(ConfigError::OutOfRange {
                key: "network.point_feature_dim".into(),
                reason: format!("1 to {MAX_HIDDEN_WIDTH} units"),
            });
        }
        if self.cnn_strides.len() != self.cnn_channels.len()
            || self
                .cnn_strides
                .iter()
                .any(|&s| s == 0 || s > MAX_CNN_STRIDE)
        {
            return Err(ConfigError::OutOfRange {
                key: "network.cnn_strides".into(),
                reason: format!(
                    "one stride of 1 to {MAX_CNN_STRIDE} per entry of network.cnn_channels \
                     ({} given for {})",
                    self.cnn_strides.len(),
                    self.cnn_channels.len()
                ),
            });
        }
        Ok(())
    }

    /// Tiny widths for tests and smoke runs, where the networks' speed and not their skill
    /// matters (whole-process tests, deploy's weight checks).
    pub fn small() -> Self {
        Self {
            proprio_encoder_hidden: vec![32, 16],
            proprio_decoder_hidden: vec![8],
            ground_encoder_hidden: vec![8],
            space_encoder_hidden: vec![8],
            feature_encoder_hidden: vec![8],
            actor_hidden: vec![32, 16],
            critic_hidden: vec![8],
            point_mlp_hidden: vec![4],
            point_feature_dim: 8,
            cnn_channels: vec![2, 3],
            ..Self::default()
        }
    }
}
