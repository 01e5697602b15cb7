//! The PPL networks of SPEC §4 and the policy the workers and deploy run.
//!
//! [`PplNetworks`] holds all seven networks (MLPs, but for the scan encoders of the
//! PointNet and CNN variants) and the actor's log σ in one flat parameter vector
//! (what the learner optimises and the wire carries); [`PolicyNetworks`] is the part that
//! acts — proprioception encoder ("estimator") and actor — with an allocation-free batched
//! forward for rollout workers and a single-sample path for deploy.
//!
//! Data flow (Fig. 2 of the paper), per sample:
//! - estimator: o_H (210) → e = [v̂ (3), ĉ logits (6), ẑ (20)]
//! - actor: [o_p, command, v̂, sigmoid(ĉ), ẑ] (74) → μ (12); action ~ N(μ, diag(exp(log σ))²)
//! - decoder: [v̂, sigmoid(ĉ), ẑ] (29) → ô_{t+1} (42)
//! - ground encoder: ground scan (720 for PPL; the privileged view's half) → z_g (187); space
//!   encoder: space scan (720) → z_o (90)
//! - feature encoder: [z_g, z_o] (277) → z_l (20)
//! - critic: [o_p, privileged (scaled), z_g, z_o, command] (350) → V

use super::cnn::CnnShape;
use super::encoder::{EncoderShape, EncoderWorkspace};
use super::gaussian::sample_gaussian_actions;
use super::mlp::{Mlp, MlpShape, MlpWorkspace};
use super::normalizer::ProprioNormalizer;
use super::pointnet::PointNetShape;
use super::Scalar;
use crate::config::{NetworkConfig, TerrainEncoder};
use crate::layout::{
    ACTOR_INPUT_DIM, COMMAND_DIM, CRITIC_INPUT_DIM, DEPTH_CAMERAS, DEPTH_HALF_DIM, DEPTH_HALF_ROWS,
    DEPTH_IMAGE_SIDE, ESTIMATE_COLLISION_LOGITS, ESTIMATE_DIM, GROUND_LATENT_DIM, HISTORY_DIM,
    LATENT_DIM, NUM_JOINTS, PRIVILEGED_DIM, PROPRIO_DIM, SCAN_HALF_DIM, SPACE_LATENT_DIM,
};
use crate::symmetry::{is_right_half, joint_mirror, Mirror};
use rand::Rng;
use std::ops::Range;

/// The seven networks of PPL, in the order their parameters are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Network {
    /// Proprioception encoder: o_H (210) → [v̂, ĉ, ẑ] (29).
    Estimator,
    /// Proprioception decoder: [v̂, sigmoid(ĉ), ẑ] (29) → ô_{t+1} (42).
    Decoder,
    /// Ground encoder: ground scan (720) → z_g (187).
    GroundEncoder,
    /// Space encoder: space scan (720) → z_o (90).
    SpaceEncoder,
    /// Feature encoder: [z_g, z_o] (277) → z_l (20).
    FeatureEncoder,
    /// Actor: [o_p, command, v̂, sigmoid(ĉ), ẑ] (74) → μ (12).
    Actor,
    /// Critic: [o_p, privileged, z_g, z_o, command] (350) → V (1).
    Critic,
}

impl Network {
    /// All networks in storage order.
    pub const ALL: [Network; 7] = [
        Network::Estimator,
        Network::Decoder,
        Network::GroundEncoder,
        Network::SpaceEncoder,
        Network::FeatureEncoder,
        Network::Actor,
        Network::Critic,
    ];

    /// The `state_dict` prefix of this network's `nn.Sequential`.
    pub fn name(self) -> &'static str {
        match self {
            Network::Estimator => "estimator",
            Network::Decoder => "decoder",
            Network::GroundEncoder => "ground_encoder",
            Network::SpaceEncoder => "space_encoder",
            Network::FeatureEncoder => "feature_encoder",
            Network::Actor => "actor",
            Network::Critic => "critic",
        }
    }

    /// Input and output widths, fixed by [`crate::layout`] but for the ground and space
    /// encoders' inputs, which are the privileged view's `scan_dims` (ground, space:
    /// [`crate::config::PrivilegedView::half_dims`]).
    pub fn io_dims(self, (ground_dim, space_dim): (usize, usize)) -> (usize, usize) {
        match self {
            Network::Estimator => (HISTORY_DIM, ESTIMATE_DIM),
            Network::Decoder => (ESTIMATE_DIM, PROPRIO_DIM),
            Network::GroundEncoder => (ground_dim, GROUND_LATENT_DIM),
            Network::SpaceEncoder => (space_dim, SPACE_LATENT_DIM),
            Network::FeatureEncoder => (GROUND_LATENT_DIM + SPACE_LATENT_DIM, LATENT_DIM),
            Network::Actor => (ACTOR_INPUT_DIM, NUM_JOINTS),
            Network::Critic => (CRITIC_INPUT_DIM, 1),
        }
    }

    /// Hidden widths of this network in `config`.
    pub fn hidden(self, config: &NetworkConfig) -> &[usize] {
        match self {
            Network::Estimator => &config.proprio_encoder_hidden,
            Network::Decoder => &config.proprio_decoder_hidden,
            Network::GroundEncoder => &config.ground_encoder_hidden,
            Network::SpaceEncoder => &config.space_encoder_hidden,
            Network::FeatureEncoder => &config.feature_encoder_hidden,
            Network::Actor => &config.actor_hidden,
            Network::Critic => &config.critic_hidden,
        }
    }

    /// The MLP shape of this network under `config`, its encoders taking `scan_dims`.
    pub fn shape(self, config: &NetworkConfig, scan_dims: (usize, usize)) -> MlpShape {
        let (input, output) = self.io_dims(scan_dims);
        MlpShape::new(input, self.hidden(config), output)
    }

    /// Whether this is one of the two scan encoders, the networks whose kind
    /// `network.terrain_encoder` chooses.
    pub fn is_scan_encoder(self) -> bool {
        matches!(self, Network::GroundEncoder | Network::SpaceEncoder)
    }

    /// The shape of this network under `config`: [`Network::shape`]'s MLP, or for a scan
    /// encoder with `terrain_encoder = "point_net"` a PointNet over `scan_dim / 3` points of
    /// (x, y, z), its per-point MLP `3 → point_mlp_hidden → point_feature_dim` and its head
    /// `point_feature_dim → hidden → latent`; with `terrain_encoder = "cnn"` a CNN over the
    /// four cameras' half images of the depth view (`cnn_channels` at `cnn_strides`) and its
    /// head `features → hidden → latent`.
    ///
    /// # Panics
    /// For a PointNet encoder whose scan width is not a positive multiple of 3, or a CNN
    /// encoder whose scan width is not the depth view's half or whose layers do not fit it
    /// (the config and the weights reader refuse such pairings first: [`point_net_fits`],
    /// [`cnn_fits`]).
    pub fn encoder_shape(self, config: &NetworkConfig, scan_dims: (usize, usize)) -> EncoderShape {
        if self.is_scan_encoder() && config.terrain_encoder == TerrainEncoder::Cnn {
            let (input, output) = self.io_dims(scan_dims);
            assert!(
                cnn_fits(config, input),
                "a CNN encoder of channels {:?} at strides {:?} takes the depth view's half \
                 ({DEPTH_HALF_DIM} values), not {input} values",
                config.cnn_channels,
                config.cnn_strides
            );
            return EncoderShape::Cnn(CnnShape::new(
                DEPTH_CAMERAS,
                (DEPTH_HALF_ROWS, DEPTH_IMAGE_SIDE),
                (
                    config.cnn_channels.as_slice(),
                    config.cnn_strides.as_slice(),
                ),
                self.hidden(config),
                output,
            ));
        }
        if self.is_scan_encoder() && config.terrain_encoder == TerrainEncoder::PointNet {
            let (input, output) = self.io_dims(scan_dims);
            assert!(
                point_net_fits(input),
                "a PointNet encoder takes points of 3 coordinates, not {input} values"
            );
            EncoderShape::PointNet(PointNetShape::new(
                input / POINT_DIM,
                POINT_DIM,
                &config.point_mlp_hidden,
                config.point_feature_dim,
                self.hidden(config),
                output,
            ))
        } else {
            EncoderShape::Mlp(self.shape(config, scan_dims))
        }
    }
}

/// Coordinates per point of a PointNet encoder's input: x, y, z in the base frame.
pub const POINT_DIM: usize = 3;

/// Whether a scan half of `values` values is a PointNet's input: at least one point of
/// [`POINT_DIM`] coordinates, and whole points.
pub fn point_net_fits(values: usize) -> bool {
    values > 0 && values.is_multiple_of(POINT_DIM)
}

/// Whether a scan half of `values` values is the input of `config`'s CNN encoder: the depth
/// view's half ([`DEPTH_HALF_DIM`]: [`DEPTH_CAMERAS`] images of [`DEPTH_HALF_ROWS`] ×
/// [`DEPTH_IMAGE_SIDE`]), with layers that fit those images.
pub fn cnn_fits(config: &NetworkConfig, values: usize) -> bool {
    values == DEPTH_HALF_DIM
        && CnnShape::fits(
            DEPTH_CAMERAS,
            (DEPTH_HALF_ROWS, DEPTH_IMAGE_SIDE),
            (
                config.cnn_channels.as_slice(),
                config.cnn_strides.as_slice(),
            ),
        )
}

/// The collision logit of a policy without the collision estimator (the paper's w/o CE and
/// baseline): sigmoid(−30) ≈ 9e-14, so the actor's and decoder's ĉ inputs are zero in f32
/// arithmetic to 13 digits, while every parameter stays finite.
pub const ABSENT_COLLISION_LOGIT: f32 = -30.0;

/// The encoders' inputs of PPL itself: the polar point cloud, 720 ground + 720 space ranges.
pub const POLAR_SCAN_DIMS: (usize, usize) = (SCAN_HALF_DIM, SCAN_HALF_DIM);

/// Where each network's parameters sit in the flat parameter vector; log σ comes last.
#[derive(Debug, Clone, PartialEq)]
pub struct PplLayout {
    config: NetworkConfig,
    scan_dims: (usize, usize),
    shapes: Vec<EncoderShape>,
    offsets: Vec<usize>,
}

impl PplLayout {
    /// The layout of `config`'s hidden widths with PPL's polar encoders ([`POLAR_SCAN_DIMS`]).
    pub fn new(config: &NetworkConfig) -> Self {
        Self::with_scan_dims(config, POLAR_SCAN_DIMS)
    }

    /// The layout of `config`'s hidden widths with ground and space encoders that take
    /// `scan_dims` values (a privileged view's [`crate::config::PrivilegedView::half_dims`];
    /// a width of 0, the elevation map's space half, makes that encoder a learned constant).
    /// The encoders are `config.terrain_encoder`'s kind ([`Network::encoder_shape`]).
    ///
    /// # Panics
    /// As [`Network::encoder_shape`]: PointNet encoders with scans that are not points, CNN
    /// encoders with scans that are not depth images.
    pub fn with_scan_dims(config: &NetworkConfig, scan_dims: (usize, usize)) -> Self {
        let shapes: Vec<EncoderShape> = Network::ALL
            .iter()
            .map(|n| n.encoder_shape(config, scan_dims))
            .collect();
        let mut offsets = Vec::with_capacity(shapes.len() + 1);
        let mut next = 0;
        for shape in &shapes {
            offsets.push(next);
            next += shape.parameter_count();
        }
        offsets.push(next);
        Self {
            config: config.clone(),
            scan_dims,
            shapes,
            offsets,
        }
    }

    /// The hidden widths this layout was made from.
    pub fn config(&self) -> &NetworkConfig {
        &self.config
    }

    /// The ground and space encoders' input widths.
    pub fn scan_dims(&self) -> (usize, usize) {
        self.scan_dims
    }

    /// Shape of one network that is an MLP: every network but a PointNet or CNN scan encoder.
    ///
    /// # Panics
    /// For a PointNet or CNN encoder (a programming error: the scan encoders go through
    /// [`PplLayout::encoder`]).
    pub fn shape(&self, network: Network) -> &MlpShape {
        self.shapes[network as usize]
            .as_mlp()
            .unwrap_or_else(|| panic!("{} is not an MLP", network.name()))
    }

    /// Shape of one network, of any kind (the scan encoders may be PointNets or CNNs).
    pub fn encoder(&self, network: Network) -> &EncoderShape {
        &self.shapes[network as usize]
    }

    /// Range of one network's parameters in the flat vector.
    pub fn range(&self, network: Network) -> Range<usize> {
        let i = network as usize;
        self.offsets[i]..self.offsets[i + 1]
    }

    /// Range of the actor's log σ (12) in the flat vector.
    pub fn log_std_range(&self) -> Range<usize> {
        let start = self.offsets[Network::ALL.len()];
        start..start + NUM_JOINTS
    }

    /// Total number of parameters.
    pub fn parameter_count(&self) -> usize {
        self.log_std_range().end
    }

    /// The parameters that produce the collision logits ĉ, as ranges of the flat vector: the
    /// rows [`ESTIMATE_COLLISION_LOGITS`] of the estimator's last weight `[out, in]` and
    /// bias. A run without the collision estimator (`ppo.collision_estimator = false`, the
    /// paper's w/o CE and baseline) holds them fixed ([`PplNetworks::remove_collision_estimate`]).
    pub fn collision_estimate_ranges(&self) -> [Range<usize>; 2] {
        let shape = self.shape(Network::Estimator);
        let last = shape.num_layers() - 1;
        let (input, _) = shape.layer_dims(last);
        let offset = self.range(Network::Estimator).start;
        let weight = shape.weight_range(last).start + offset;
        let bias = shape.bias_range(last).start + offset;
        let rows = ESTIMATE_COLLISION_LOGITS;
        [
            weight + rows.start * input..weight + rows.end * input,
            bias + rows.start..bias + rows.end,
        ]
    }
}

/// All PPL parameters: seven MLPs and log σ, in one flat vector laid out by [`PplLayout`].
#[derive(Debug, Clone, PartialEq)]
pub struct PplNetworks<T> {
    layout: PplLayout,
    parameters: Vec<T>,
}

impl<T: Scalar> PplNetworks<T> {
    /// PyTorch-initialised networks with log σ = ln(`initial_action_std`), PPL's polar
    /// encoders.
    pub fn new<R: Rng + ?Sized>(
        config: &NetworkConfig,
        initial_action_std: f64,
        rng: &mut R,
    ) -> Self {
        Self::with_layout(PplLayout::new(config), initial_action_std, rng)
    }

    /// PyTorch-initialised networks of `layout` with log σ = ln(`initial_action_std`).
    pub fn with_layout<R: Rng + ?Sized>(
        layout: PplLayout,
        initial_action_std: f64,
        rng: &mut R,
    ) -> Self {
        let mut parameters = vec![T::ZERO; layout.parameter_count()];
        for network in Network::ALL {
            layout
                .encoder(network)
                .initialize(&mut parameters[layout.range(network)], rng);
        }
        let log_std = T::from_f64(initial_action_std.ln());
        parameters[layout.log_std_range()]
            .iter_mut()
            .for_each(|s| *s = log_std);
        Self { layout, parameters }
    }

    /// Networks from a flat parameter vector, or `None` if its length does not fit `config`
    /// with PPL's polar encoders.
    pub fn from_parameters(config: &NetworkConfig, parameters: Vec<T>) -> Option<Self> {
        Self::from_layout_parameters(PplLayout::new(config), parameters)
    }

    /// Networks of `layout` from a flat parameter vector, or `None` if its length does not
    /// fit.
    pub fn from_layout_parameters(layout: PplLayout, parameters: Vec<T>) -> Option<Self> {
        (parameters.len() == layout.parameter_count()).then_some(Self { layout, parameters })
    }

    /// The layout.
    pub fn layout(&self) -> &PplLayout {
        &self.layout
    }

    /// Turns left–right canonicalization on or off (`network.mirror_canonicalization`):
    /// how the networks are applied, not their parameters, so a run may change it when it
    /// resumes or starts from another run's networks.
    pub fn set_mirror_canonicalization(&mut self, on: bool) {
        self.layout.config.mirror_canonicalization = on;
    }

    /// The flat parameter vector (the wire's and the optimiser's view).
    pub fn parameters(&self) -> &[T] {
        &self.parameters
    }

    /// The flat parameter vector, mutable.
    pub fn parameters_mut(&mut self) -> &mut [T] {
        &mut self.parameters
    }

    /// One network's parameters.
    pub fn network(&self, network: Network) -> &[T] {
        &self.parameters[self.layout.range(network)]
    }

    /// The actor's log σ.
    pub fn log_std(&self) -> &[T] {
        &self.parameters[self.layout.log_std_range()]
    }

    /// Takes the collision estimate out of the policy: ĉ's weights become zero and its biases
    /// [`ABSENT_COLLISION_LOGIT`], so ĉ is that constant for every input and the actor and
    /// decoder see sigmoid(ĉ) ≈ 1e-13 there: zeros, as if those inputs were removed, and what
    /// a walker's estimator says on open ground. What a run without the collision estimator
    /// starts from and keeps.
    pub fn remove_collision_estimate(&mut self) {
        let [weight, bias] = self.layout.collision_estimate_ranges();
        self.parameters[weight].fill(T::ZERO);
        self.parameters[bias].fill(T::from_f64(f64::from(ABSENT_COLLISION_LOGIT)));
    }

    /// The same networks in another precision.
    pub fn cast<U: Scalar>(&self) -> PplNetworks<U> {
        PplNetworks {
            layout: self.layout.clone(),
            parameters: self
                .parameters
                .iter()
                .map(|&p| U::from_f64(p.to_f64()))
                .collect(),
        }
    }
}

impl PplNetworks<f32> {
    /// The privileged terrain latent z_l of a batch (eq. 7): the ground and space encoders on
    /// the two scan halves (`ground_scan [batch, ground input]`, `space_scan [batch, space
    /// input]`, as the worker sends them), then the feature encoder on `[z_g, z_o]`; returns
    /// `[batch, 20]`. The target the estimator's ẑ learns, for diagnostics (paper Fig. 6).
    ///
    /// # Panics
    /// If a scan length disagrees with `batch` and the encoders' input widths.
    pub fn terrain_latent<'w>(
        &self,
        ground_scan: &[f32],
        space_scan: &[f32],
        batch: usize,
        workspace: &'w mut TerrainLatentWorkspace,
    ) -> &'w [f32] {
        let ground_dim = self.layout.encoder(Network::GroundEncoder).output_dim();
        let space_dim = self.layout.encoder(Network::SpaceEncoder).output_dim();
        let ground = self.layout.encoder(Network::GroundEncoder).forward(
            self.network(Network::GroundEncoder),
            ground_scan,
            batch,
            &mut workspace.ground,
        );
        let space = self.layout.encoder(Network::SpaceEncoder).forward(
            self.network(Network::SpaceEncoder),
            space_scan,
            batch,
            &mut workspace.space,
        );
        let width = ground_dim + space_dim;
        workspace.feature_input.resize(batch * width, 0.0);
        for (i, row) in workspace
            .feature_input
            .chunks_exact_mut(width)
            .take(batch)
            .enumerate()
        {
            row[..ground_dim].copy_from_slice(&ground[i * ground_dim..][..ground_dim]);
            row[ground_dim..].copy_from_slice(&space[i * space_dim..][..space_dim]);
        }
        self.layout.shape(Network::FeatureEncoder).forward(
            self.network(Network::FeatureEncoder),
            &workspace.feature_input[..batch * width],
            batch,
            &mut workspace.feature,
        )
    }

    /// The acting part (estimator, actor, log σ) with the given normaliser.
    pub fn to_policy_networks(&self, normalizer: Option<ProprioNormalizer>) -> PolicyNetworks {
        let mlp = |network: Network| {
            Mlp::from_parameters(
                self.layout.shape(network).clone(),
                self.network(network).to_vec(),
            )
        };
        PolicyNetworks {
            config: self.layout.config.clone(),
            estimator: mlp(Network::Estimator).unwrap_or_else(|| unreachable!("layout-sized")),
            actor: mlp(Network::Actor).unwrap_or_else(|| unreachable!("layout-sized")),
            log_std: self.log_std().to_vec(),
            normalizer,
        }
    }
}

/// Writes the actor input `[o_p, command, v̂, sigmoid(ĉ), ẑ]` (74) of one sample.
///
/// # Panics
/// If a slice has the wrong length (a programming error).
pub fn assemble_actor_input<T: Scalar>(
    proprio: &[T],
    command: &[T],
    estimate: &[T],
    out: &mut [T],
) {
    let (head, tail) = out.split_at_mut(PROPRIO_DIM + COMMAND_DIM);
    head[..PROPRIO_DIM].copy_from_slice(proprio);
    head[PROPRIO_DIM..].copy_from_slice(command);
    assemble_decoder_input(estimate, tail);
}

/// Writes the estimate as the actor and decoder see it, `[v̂, sigmoid(ĉ), ẑ]` (29).
///
/// # Panics
/// If a slice has the wrong length (a programming error).
pub fn assemble_decoder_input<T: Scalar>(estimate: &[T], out: &mut [T]) {
    out.copy_from_slice(estimate);
    for value in &mut out[ESTIMATE_COLLISION_LOGITS] {
        *value = value.sigmoid();
    }
}

/// Writes the critic input `[o_p, privileged, z_g, z_o, command]` (350) of one sample;
/// `privileged_scaled` already carries the per-segment scales of
/// [`crate::layout::PRIVILEGED_SEGMENTS`].
///
/// # Panics
/// If a slice has the wrong length (a programming error).
pub fn assemble_critic_input<T: Scalar>(
    proprio: &[T],
    privileged_scaled: &[T],
    ground_latent: &[T],
    space_latent: &[T],
    command: &[T],
    out: &mut [T],
) {
    let mut at = 0;
    for part in [
        proprio,
        privileged_scaled,
        ground_latent,
        space_latent,
        command,
    ] {
        out[at..at + part.len()].copy_from_slice(part);
        at += part.len();
    }
    assert_eq!(at, CRITIC_INPUT_DIM);
}

/// Offsets of the critic-input parts, for routing the critic's input gradient.
pub mod critic_input {
    use super::*;
    /// z_g inside the critic input.
    pub const GROUND_LATENT: Range<usize> =
        PROPRIO_DIM + PRIVILEGED_DIM..PROPRIO_DIM + PRIVILEGED_DIM + GROUND_LATENT_DIM;
    /// z_o inside the critic input.
    pub const SPACE_LATENT: Range<usize> = GROUND_LATENT.end..GROUND_LATENT.end + SPACE_LATENT_DIM;
}

/// Offset of the estimate `[v̂, sigmoid(ĉ), ẑ]` inside the actor input.
pub const ACTOR_INPUT_ESTIMATE: Range<usize> = PROPRIO_DIM + COMMAND_DIM..ACTOR_INPUT_DIM;

/// Buffers for [`PplNetworks::terrain_latent`]; they grow to the largest batch seen.
#[derive(Debug, Clone, Default)]
pub struct TerrainLatentWorkspace {
    ground: EncoderWorkspace<f32>,
    space: EncoderWorkspace<f32>,
    feature_input: Vec<f32>,
    feature: MlpWorkspace<f32>,
}

/// The acting networks: estimator and actor (plus log σ and the optional normaliser), what
/// rollout workers and deploy run.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyNetworks {
    pub(crate) config: NetworkConfig,
    pub(crate) estimator: Mlp<f32>,
    pub(crate) actor: Mlp<f32>,
    pub(crate) log_std: Vec<f32>,
    pub(crate) normalizer: Option<ProprioNormalizer>,
}

/// What one batched policy pass produced, borrowed from the workspace.
#[derive(Debug)]
pub struct PolicyOutput<'w> {
    /// Estimator output `[batch, 29]`: v̂ (m/s), ĉ logits, ẑ.
    pub estimate: &'w [f32],
    /// Action mean μ `[batch, 12]`.
    pub action_mean: &'w [f32],
}

/// Caller-owned buffers of [`PolicyNetworks::forward`]; one per worker thread.
#[derive(Debug, Clone)]
pub struct PolicyWorkspace {
    networks: NetworkBuffers,
    /// Made on the first pass of a canonicalized policy.
    canonical: Option<Box<CanonicalBuffers>>,
}

/// The estimator's and actor's buffers.
#[derive(Debug, Clone)]
struct NetworkBuffers {
    estimator: MlpWorkspace<f32>,
    actor: MlpWorkspace<f32>,
    history: Vec<f32>,
    actor_input: Vec<f32>,
}

/// A canonicalized policy's mirrored inputs and its outputs in the world's frame
/// (`network.mirror_canonicalization`).
#[derive(Debug, Clone)]
struct CanonicalBuffers {
    mirror: Mirror,
    right_half: Vec<bool>,
    history: Vec<f32>,
    proprio: Vec<f32>,
    command: Vec<f32>,
    estimate: Vec<f32>,
    action_mean: Vec<f32>,
    scratch: Vec<f32>,
}

impl CanonicalBuffers {
    fn new() -> Self {
        Self {
            mirror: Mirror::go2(),
            right_half: Vec::new(),
            history: Vec::new(),
            proprio: Vec::new(),
            command: Vec::new(),
            estimate: Vec::new(),
            action_mean: Vec::new(),
            scratch: Vec::new(),
        }
    }

    /// Which rows of `command` are in the right half ([`is_right_half`]).
    fn mark_right_half(&mut self, command: &[f32]) {
        self.right_half.clear();
        self.right_half
            .extend(command.chunks_exact(COMMAND_DIM).map(is_right_half));
    }

    /// The inputs with every row [`Self::mark_right_half`] found mirrored into the left half.
    fn canonical_inputs(&mut self, history: &[f32], proprio: &[f32], command: &[f32]) {
        for (buffer, input, mirror) in [
            (&mut self.history, history, &self.mirror.history),
            (&mut self.proprio, proprio, &self.mirror.proprio),
            (&mut self.command, command, &self.mirror.command),
        ] {
            buffer.clear();
            buffer.extend_from_slice(input);
            mirror.mirror_rows_where(buffer, &self.right_half, &mut self.scratch);
        }
    }

    /// The networks' outputs with every right-half row mirrored back.
    fn world_outputs(&mut self, output: PolicyOutput<'_>) {
        for (buffer, values, mirror) in [
            (&mut self.estimate, output.estimate, &self.mirror.estimate),
            (
                &mut self.action_mean,
                output.action_mean,
                &self.mirror.actions,
            ),
        ] {
            buffer.clear();
            buffer.extend_from_slice(values);
            mirror.mirror_rows_where(buffer, &self.right_half, &mut self.scratch);
        }
    }
}

impl PolicyWorkspace {
    /// Buffers for batches of up to `batch` environments (larger batches grow them once).
    pub fn new(policy: &PolicyNetworks, batch: usize) -> Self {
        Self {
            networks: NetworkBuffers {
                estimator: MlpWorkspace::new(policy.estimator.shape(), batch),
                actor: MlpWorkspace::new(policy.actor.shape(), batch),
                history: vec![0.0; batch * HISTORY_DIM],
                actor_input: vec![0.0; batch * ACTOR_INPUT_DIM],
            },
            canonical: None,
        }
    }
}

impl PolicyNetworks {
    /// The same networks with `normalizer` in place of their own (e.g. to check an export
    /// path that the shipped policies, trained without one, do not reach).
    pub fn with_normalizer(mut self, normalizer: Option<ProprioNormalizer>) -> Self {
        self.normalizer = normalizer;
        self
    }

    /// The same networks, canonicalized or not (`network.mirror_canonicalization`): e.g. to
    /// evaluate a policy trained without canonicalization as its left half and that half's
    /// mirror image.
    pub fn with_mirror_canonicalization(mut self, on: bool) -> Self {
        self.config.mirror_canonicalization = on;
        self
    }

    /// The hidden widths these networks were built with.
    pub fn config(&self) -> &NetworkConfig {
        &self.config
    }

    /// The proprioception encoder.
    pub fn estimator(&self) -> &Mlp<f32> {
        &self.estimator
    }

    /// The actor's mean network.
    pub fn actor(&self) -> &Mlp<f32> {
        &self.actor
    }

    /// The actor's log σ (12).
    pub fn log_std(&self) -> &[f32] {
        &self.log_std
    }

    /// The observation normaliser, if the run uses one.
    pub fn normalizer(&self) -> Option<&ProprioNormalizer> {
        self.normalizer.as_ref()
    }

    /// Batched forward for `batch` environments: `history [batch, 210]` (oldest frame first),
    /// `proprio [batch, 42]` (the newest frame, o_t), `command [batch, 3]` (already scaled).
    /// A canonicalized policy (`network.mirror_canonicalization`) runs the networks on the
    /// mirror image of every right-half row ([`is_right_half`]) and mirrors its action and
    /// estimate back (ẑ stays in the networks' frame: [`crate::symmetry::estimate_mirror`]).
    /// Allocates nothing once the workspace has seen a batch this large.
    ///
    /// # Panics
    /// If an input length disagrees with `batch` (a programming error).
    pub fn forward<'w>(
        &self,
        history: &[f32],
        proprio: &[f32],
        command: &[f32],
        batch: usize,
        workspace: &'w mut PolicyWorkspace,
    ) -> PolicyOutput<'w> {
        assert_eq!(history.len(), batch * HISTORY_DIM, "history length");
        assert_eq!(proprio.len(), batch * PROPRIO_DIM, "proprio length");
        assert_eq!(command.len(), batch * COMMAND_DIM, "command length");
        let PolicyWorkspace {
            networks,
            canonical,
        } = workspace;
        if !self.config.mirror_canonicalization {
            return self.forward_networks(history, proprio, command, batch, networks);
        }
        let canonical = canonical.get_or_insert_with(|| Box::new(CanonicalBuffers::new()));
        canonical.mark_right_half(command);
        if !canonical.right_half.contains(&true) {
            return self.forward_networks(history, proprio, command, batch, networks);
        }
        canonical.canonical_inputs(history, proprio, command);
        let output = self.forward_networks(
            &canonical.history,
            &canonical.proprio,
            &canonical.command,
            batch,
            networks,
        );
        canonical.world_outputs(output);
        PolicyOutput {
            estimate: &canonical.estimate,
            action_mean: &canonical.action_mean,
        }
    }

    /// The estimator and the actor on inputs as given (the networks' own frame).
    fn forward_networks<'w>(
        &self,
        history: &[f32],
        proprio: &[f32],
        command: &[f32],
        batch: usize,
        workspace: &'w mut NetworkBuffers,
    ) -> PolicyOutput<'w> {
        if workspace.history.len() < batch * HISTORY_DIM {
            workspace.history.resize(batch * HISTORY_DIM, 0.0);
            workspace.actor_input.resize(batch * ACTOR_INPUT_DIM, 0.0);
        }
        let history_input: &[f32] = match &self.normalizer {
            Some(normalizer) => {
                let buffer = &mut workspace.history[..batch * HISTORY_DIM];
                buffer.copy_from_slice(history);
                normalizer.normalize(buffer);
                buffer
            }
            None => history,
        };
        let estimate = self
            .estimator
            .forward(history_input, batch, &mut workspace.estimator);
        let actor_input = &mut workspace.actor_input[..batch * ACTOR_INPUT_DIM];
        for (sample, out) in actor_input.chunks_exact_mut(ACTOR_INPUT_DIM).enumerate() {
            assemble_actor_input(
                &proprio[sample * PROPRIO_DIM..][..PROPRIO_DIM],
                &command[sample * COMMAND_DIM..][..COMMAND_DIM],
                &estimate[sample * ESTIMATE_DIM..][..ESTIMATE_DIM],
                out,
            );
            if let Some(normalizer) = &self.normalizer {
                normalizer.normalize(&mut out[..PROPRIO_DIM]);
            }
        }
        let action_mean = self.actor.forward(actor_input, batch, &mut workspace.actor);
        PolicyOutput {
            estimate,
            action_mean,
        }
    }

    /// Gaussian actions around `action_mean` (`[batch, 12]`, from [`Self::forward`]) and
    /// their log-probabilities, as the rollout workers act. A right-half row of a
    /// canonicalized policy draws with σ's legs swapped (the mirror of the networks'
    /// Gaussian; its density is the networks' density of the mirrored action).
    ///
    /// # Panics
    /// If the lengths disagree (a programming error).
    pub fn sample_actions<R: Rng + ?Sized>(
        &self,
        action_mean: &[f32],
        command: &[f32],
        rng: &mut R,
        actions: &mut [f32],
        log_probs: &mut [f32],
    ) {
        if !self.config.mirror_canonicalization {
            sample_gaussian_actions(action_mean, &self.log_std, rng, actions, log_probs);
            return;
        }
        assert_eq!(
            command.len(),
            log_probs.len() * COMMAND_DIM,
            "command length"
        );
        let legs_swapped = joint_mirror();
        let mut mirrored_log_std = [0.0; NUM_JOINTS];
        for (joint, value) in mirrored_log_std.iter_mut().enumerate() {
            *value = self.log_std[legs_swapped.entry(joint).0];
        }
        for (((mean, command), action), log_prob) in action_mean
            .chunks_exact(NUM_JOINTS)
            .zip(command.chunks_exact(COMMAND_DIM))
            .zip(actions.chunks_exact_mut(NUM_JOINTS))
            .zip(log_probs.chunks_exact_mut(1))
        {
            let log_std: &[f32] = if is_right_half(command) {
                &mirrored_log_std
            } else {
                &self.log_std
            };
            sample_gaussian_actions(mean, log_std, rng, action, log_prob);
        }
    }

    /// Single-sample path for deploy: the deterministic action μ (12) and the estimate (29)
    /// of one robot. `workspace` may be made with batch 1.
    ///
    /// # Panics
    /// If an input length is wrong (a programming error).
    pub fn act_deterministic(
        &self,
        history: &[f32],
        proprio: &[f32],
        command: &[f32],
        workspace: &mut PolicyWorkspace,
    ) -> ([f32; NUM_JOINTS], [f32; ESTIMATE_DIM]) {
        let output = self.forward(history, proprio, command, 1, workspace);
        let mut action = [0.0; NUM_JOINTS];
        action.copy_from_slice(output.action_mean);
        let mut estimate = [0.0; ESTIMATE_DIM];
        estimate.copy_from_slice(output.estimate);
        (action, estimate)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::symmetry::SignedPermutation;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn terrain_latent_is_the_feature_encoder_on_both_scan_encodings() {
        let config = NetworkConfig {
            ground_encoder_hidden: vec![8],
            space_encoder_hidden: vec![8],
            feature_encoder_hidden: vec![8],
            ..NetworkConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let networks: PplNetworks<f32> = PplNetworks::new(&config, 0.5, &mut rng);
        let layout = networks.layout();
        let (ground_in, space_in) = (
            layout.shape(Network::GroundEncoder).input_dim(),
            layout.shape(Network::SpaceEncoder).input_dim(),
        );
        let batch = 3;
        let ground: Vec<f32> = (0..batch * ground_in)
            .map(|i| ((i * 5) % 11) as f32 * 0.09)
            .collect();
        let space: Vec<f32> = (0..batch * space_in)
            .map(|i| ((i * 3) % 7) as f32 * 0.14)
            .collect();
        let mut workspace = TerrainLatentWorkspace::default();
        let latent = networks
            .terrain_latent(&ground, &space, batch, &mut workspace)
            .to_vec();
        assert_eq!(latent.len(), batch * LATENT_DIM);
        let single = |network: Network, input: &[f32]| {
            let shape = layout.shape(network);
            let mut ws = MlpWorkspace::new(shape, 1);
            shape
                .forward(networks.network(network), input, 1, &mut ws)
                .to_vec()
        };
        for b in 0..batch {
            let mut features = single(
                Network::GroundEncoder,
                &ground[b * ground_in..][..ground_in],
            );
            features.extend(single(
                Network::SpaceEncoder,
                &space[b * space_in..][..space_in],
            ));
            let expected = single(Network::FeatureEncoder, &features);
            for (got, want) in latent[b * LATENT_DIM..][..LATENT_DIM].iter().zip(&expected) {
                assert!((got - want).abs() < 1e-5, "sample {b}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn policy_forward_follows_the_documented_data_flow() {
        let config = NetworkConfig {
            proprio_encoder_hidden: vec![16],
            actor_hidden: vec![16, 8],
            ..NetworkConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let networks: PplNetworks<f32> = PplNetworks::new(&config, 0.5, &mut rng);
        let mut normalizer = ProprioNormalizer::default();
        let frames: Vec<f32> = (0..PROPRIO_DIM * 4)
            .map(|i| (i % 13) as f32 * 0.1)
            .collect();
        normalizer.update(&frames);
        let policy = networks.to_policy_networks(Some(normalizer.clone()));
        assert!((policy.log_std()[0] - 0.5_f32.ln()).abs() < 1e-6);
        let batch = 3;
        let history: Vec<f32> = (0..batch * HISTORY_DIM)
            .map(|i| ((i * 7) % 19) as f32 * 0.05 - 0.4)
            .collect();
        let proprio: Vec<f32> = (0..batch)
            .flat_map(|b| {
                history[b * HISTORY_DIM + HISTORY_DIM - PROPRIO_DIM..][..PROPRIO_DIM].to_vec()
            })
            .collect();
        let command = vec![0.3_f32; batch * COMMAND_DIM];
        let mut workspace = PolicyWorkspace::new(&policy, 1);
        let output = policy.forward(&history, &proprio, &command, batch, &mut workspace);
        let (estimate, mean) = (output.estimate.to_vec(), output.action_mean.to_vec());
        for b in 0..batch {
            // By hand: normalise, estimate, assemble [o_p, cmd, v̂, σ(ĉ), ẑ], act.
            let mut h = history[b * HISTORY_DIM..][..HISTORY_DIM].to_vec();
            normalizer.normalize(&mut h);
            let mut est_ws = MlpWorkspace::new(policy.estimator().shape(), 1);
            let e = policy.estimator().forward(&h, 1, &mut est_ws).to_vec();
            let mut o = proprio[b * PROPRIO_DIM..][..PROPRIO_DIM].to_vec();
            normalizer.normalize(&mut o);
            let mut input = o.clone();
            input.extend_from_slice(&command[b * 3..][..3]);
            input.extend_from_slice(&e[..3]);
            input.extend(e[3..9].iter().map(|&x| 1.0 / (1.0 + (-x).exp())));
            input.extend_from_slice(&e[9..]);
            let mut actor_ws = MlpWorkspace::new(policy.actor().shape(), 1);
            let m = policy.actor().forward(&input, 1, &mut actor_ws).to_vec();
            for (a, b) in e.iter().zip(&estimate[b * ESTIMATE_DIM..][..ESTIMATE_DIM]) {
                assert!((a - b).abs() < 1e-5);
            }
            for (a, b) in m.iter().zip(&mean[b * NUM_JOINTS..][..NUM_JOINTS]) {
                assert!((a - b).abs() < 1e-5);
            }
        }
        let (action, single_estimate) = policy.act_deterministic(
            &history[..HISTORY_DIM],
            &proprio[..PROPRIO_DIM],
            &command[..3],
            &mut workspace,
        );
        assert!(action
            .iter()
            .zip(&mean[..NUM_JOINTS])
            .all(|(a, b)| (a - b).abs() < 1e-5));
        assert!(single_estimate
            .iter()
            .zip(&estimate[..ESTIMATE_DIM])
            .all(|(a, b)| (a - b).abs() < 1e-5));
    }

    #[test]
    fn a_canonicalized_policy_is_mirror_equivariant_and_the_networks_on_the_left_half() {
        let config = NetworkConfig {
            proprio_encoder_hidden: vec![16],
            actor_hidden: vec![16, 8],
            ..NetworkConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut networks: PplNetworks<f32> = PplNetworks::new(&config, 0.5, &mut rng);
        // An asymmetric σ, so that swapping its legs shows.
        let log_std = networks.layout().log_std_range();
        for (joint, value) in networks.parameters_mut()[log_std].iter_mut().enumerate() {
            *value = -1.0 + 0.1 * joint as f32;
        }
        let plain = networks.to_policy_networks(None);
        let canonical = plain.clone().with_mirror_canonicalization(true);
        let mirror = Mirror::go2();
        let batch = 4;
        let history: Vec<f32> = (0..batch * HISTORY_DIM)
            .map(|i| ((i * 7) % 19) as f32 * 0.05 - 0.4)
            .collect();
        let proprio: Vec<f32> = (0..batch)
            .flat_map(|b| history[(b + 1) * HISTORY_DIM - PROPRIO_DIM..][..PROPRIO_DIM].to_vec())
            .collect();
        // Right side first, left side first, forward, and right with a turn.
        let command = vec![
            0.0, -0.6, 0.1, 0.0, 0.6, -0.1, 0.7, 0.0, 0.2, 0.2, -0.3, -0.4,
        ];
        let run = |policy: &PolicyNetworks, h: &[f32], p: &[f32], c: &[f32]| {
            let mut workspace = PolicyWorkspace::new(policy, batch);
            let out = policy.forward(h, p, c, batch, &mut workspace);
            (out.action_mean.to_vec(), out.estimate.to_vec())
        };
        let (mean, estimate) = run(&canonical, &history, &proprio, &command);
        let (plain_mean, plain_estimate) = run(&plain, &history, &proprio, &command);
        let mirrored = |m: &SignedPermutation, v: &[f32]| m.mirrored_rows(v);
        let (image_mean, image_estimate) = run(
            &plain,
            &mirrored(&mirror.history, &history),
            &mirrored(&mirror.proprio, &proprio),
            &mirrored(&mirror.command, &command),
        );
        let close = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6);
        for row in 0..batch {
            let joints = row * NUM_JOINTS..(row + 1) * NUM_JOINTS;
            let estimates = row * ESTIMATE_DIM..(row + 1) * ESTIMATE_DIM;
            if is_right_half(&command[row * COMMAND_DIM..][..COMMAND_DIM]) {
                // The networks on the mirror image, mirrored back (ẑ in the networks' frame).
                let want = mirrored(&mirror.actions, &image_mean[joints.clone()]);
                assert!(close(&mean[joints], &want), "row {row}");
                let want = mirrored(&mirror.estimate, &image_estimate[estimates.clone()]);
                assert!(close(&estimate[estimates], &want), "row {row}");
            } else {
                assert!(
                    close(&mean[joints.clone()], &plain_mean[joints]),
                    "row {row}"
                );
                assert!(close(
                    &estimate[estimates.clone()],
                    &plain_estimate[estimates]
                ));
            }
        }
        // Equivariance: the mirrored state's action is the mirrored action, for every row
        // with a lateral command (v_y ≠ 0; at v_y = 0 the networks are not mirrored).
        let (mean_of_image, _) = run(
            &canonical,
            &mirrored(&mirror.history, &history),
            &mirrored(&mirror.proprio, &proprio),
            &mirrored(&mirror.command, &command),
        );
        let image_of_mean = mirrored(&mirror.actions, &mean);
        for row in [0, 1, 3] {
            let joints = row * NUM_JOINTS..(row + 1) * NUM_JOINTS;
            assert!(
                close(&mean_of_image[joints.clone()], &image_of_mean[joints]),
                "row {row}"
            );
        }
        // Sampling: a right-half row's density is the networks' density of its mirror.
        let mut actions = vec![0.0; batch * NUM_JOINTS];
        let mut log_probs = vec![0.0; batch];
        canonical.sample_actions(&mean, &command, &mut rng, &mut actions, &mut log_probs);
        let canonical_actions = mirrored(&mirror.actions, &actions);
        for row in [0, 3] {
            let joints = row * NUM_JOINTS..(row + 1) * NUM_JOINTS;
            let want = super::super::gaussian_log_prob(
                &canonical_actions[joints.clone()],
                &image_mean[joints],
                canonical.log_std(),
            );
            assert!(
                (log_probs[row] - want).abs() < 1e-4,
                "row {row}: {} vs {want}",
                log_probs[row]
            );
        }
        let row = 1;
        let joints = row * NUM_JOINTS..(row + 1) * NUM_JOINTS;
        let want = super::super::gaussian_log_prob(
            &actions[joints.clone()],
            &mean[joints],
            canonical.log_std(),
        );
        assert!((log_probs[row] - want).abs() < 1e-4);
    }
}
