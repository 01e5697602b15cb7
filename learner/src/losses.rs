//! The composite loss of one minibatch and its gradient: PPO (clipped surrogate, clipped
//! value loss, entropy bonus) plus the PPL-Net estimator loss of eq. 7, back-propagated
//! through all seven networks.
//!
//! ```text
//! L = L_surrogate + c_v · L_value − c_H · H + c_e · (L_c + L_v + L_z + L_o)        (eq. 7)
//! L_surrogate = mean max(−A·r, −A·clip(r, 1 ± ε)),  r = π(a)/π_old(a)
//! L_value     = mean max((V − R)², (V_old + clip(V − V_old, ±ε) − R)²)
//! L_c = BCE(ĉ, c), L_v = MSE(v̂, v), L_z = MSE(ẑ, z_l), L_o = MSE(ô_{t+1}, o_{t+1})
//! ```
//!
//! With `ppo.mirror_loss_coef` = c_m > 0 the minibatch also pays the mirror loss of
//! Mittal et al. (2024), [`mirror_loss_and_gradient`]: c_m · MSE(μ(M s), M μ(s)), with
//! M μ(s) a constant, so that the policy learns one skill for both sides.
//!
//! Gradient paths (SPEC §4): the actor's loss reaches the estimator through v̂, sigmoid(ĉ)
//! and ẑ in its input (not detached, as the paper says); the decoder's loss reaches it too;
//! the critic's value loss reaches the ground and space encoders through z_g and z_o; L_z
//! reaches ẑ and — under [`FeatureEncoderTraining::Joint`] — z_l, the feature encoder and,
//! through it, the ground and space encoders. Under `DetachTarget` z_l is a constant in L_z
//! and the feature encoder gets no gradient at all (the critic does not read z_l).
//!
//! Means are over the minibatch (size M); a chunk of it contributes its sum divided by M, so
//! chunk gradients add up to the minibatch gradient.

use crate::distribution::{
    accumulate_log_prob_gradient, gaussian_entropy, gaussian_kl, gaussian_log_prob,
};
use crate::nn::{encoder_backward, mlp_backward, BackwardScratch, EncoderScratch};
use common::config::FeatureEncoderTraining;
use common::layout::{
    ACTOR_INPUT_DIM, COMMAND_DIM, CRITIC_INPUT_DIM, ESTIMATE_COLLISION_LOGITS, ESTIMATE_DIM,
    ESTIMATE_LATENT, ESTIMATE_VELOCITY, GROUND_LATENT_DIM, HISTORY_DIM, LATENT_DIM, NUM_JOINTS,
    PRIVILEGED_BASE_LIN_VEL, PRIVILEGED_COLLISION, PRIVILEGED_DIM, PRIVILEGED_SEGMENTS,
    PROPRIO_DIM, SPACE_LATENT_DIM,
};
use common::nn::{
    assemble_actor_input, assemble_critic_input, critic_input, EncoderWorkspace, MlpWorkspace,
    Network, PplLayout, PplNetworks, Scalar, ACTOR_INPUT_ESTIMATE,
};

/// Loss coefficients and switches (from [`common::config::PpoConfig`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossSettings {
    /// Surrogate and value clip ε.
    pub clip: f64,
    /// Use the clipped value loss.
    pub clip_value_loss: bool,
    /// c_v.
    pub value_coef: f64,
    /// c_H.
    pub entropy_coef: f64,
    /// c_e, the weight of eq. 7.
    pub estimator_coef: f64,
    /// The weight of L_z inside eq. 7 (the paper's is 1).
    pub latent_loss_coef: f64,
    /// How the feature encoder learns.
    pub feature_encoder_training: FeatureEncoderTraining,
    /// L_c on (PPL); off for the w/o CE and baseline variants, whose ĉ is taken out.
    pub collision_estimator: bool,
}

impl LossSettings {
    /// The settings of a PPO config.
    pub fn from_config(config: &common::config::PpoConfig) -> Self {
        Self {
            clip: f64::from(config.clip),
            clip_value_loss: config.clip_value_loss,
            value_coef: f64::from(config.value_coef),
            entropy_coef: f64::from(config.entropy_coef),
            estimator_coef: f64::from(config.estimator_loss_coef),
            latent_loss_coef: f64::from(config.latent_loss_coef),
            feature_encoder_training: config.feature_encoder_training,
            collision_estimator: config.collision_estimator,
        }
    }
}

/// One chunk of a minibatch, row-major, `len` samples; history and proprio already
/// normalised if the run normalises, privileged in physical units.
#[derive(Debug, Clone, Copy)]
pub struct MinibatchInputs<'a, T> {
    /// Samples.
    pub len: usize,
    /// o_H `[len, 210]`.
    pub history: &'a [T],
    /// o_p `[len, 42]`.
    pub proprio: &'a [T],
    /// Command `[len, 3]`.
    pub command: &'a [T],
    /// Privileged state `[len, 28]`.
    pub privileged: &'a [T],
    /// Ground half of the privileged view `[len, ground encoder input]` (polar: 720).
    pub ground_scan: &'a [T],
    /// Space half `[len, space encoder input]` (polar: 720; elevation map: 0).
    pub space_scan: &'a [T],
    /// Actions `[len, 12]`.
    pub actions: &'a [T],
    /// log π_old(a) `[len]`.
    pub old_log_probs: &'a [T],
    /// μ_old `[len, 12]`.
    pub old_action_means: &'a [T],
    /// σ_old `[len, 12]`.
    pub old_action_stds: &'a [T],
    /// Advantages A (normalised) `[len]`.
    pub advantages: &'a [T],
    /// Returns R `[len]`.
    pub returns: &'a [T],
    /// V_old `[len]`.
    pub old_values: &'a [T],
    /// o_p at t+1 (decoder target, not normalised) `[len, 42]`.
    pub next_proprio: &'a [T],
}

impl<'a, T> MinibatchInputs<'a, T> {
    /// The inputs from 14 buffers in field order (history, proprio, command, privileged,
    /// ground scan, space scan, actions, old log-probs, old means, old σ, advantages,
    /// returns, old values, next proprio), `len` samples each.
    ///
    /// # Panics
    /// If fewer than 14 buffers are given (a programming error).
    pub fn from_fields(fields: &'a [Vec<T>], len: usize) -> Self {
        assert!(fields.len() >= 14, "minibatch inputs need 14 buffers");
        Self {
            len,
            history: &fields[0],
            proprio: &fields[1],
            command: &fields[2],
            privileged: &fields[3],
            ground_scan: &fields[4],
            space_scan: &fields[5],
            actions: &fields[6],
            old_log_probs: &fields[7],
            old_action_means: &fields[8],
            old_action_stds: &fields[9],
            advantages: &fields[10],
            returns: &fields[11],
            old_values: &fields[12],
            next_proprio: &fields[13],
        }
    }
}

/// Each loss term's contribution to the minibatch means, and the diagnostics PPO users read.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LossTerms {
    /// Total loss L (weighted).
    pub total: f64,
    /// Clipped surrogate loss.
    pub surrogate: f64,
    /// Value loss (unweighted).
    pub value: f64,
    /// Mean entropy of the policy.
    pub entropy: f64,
    /// L_c, BCE of the collision estimate.
    pub collision_bce: f64,
    /// L_v, MSE of the velocity estimate.
    pub velocity_mse: f64,
    /// L_z, MSE of ẑ against z_l.
    pub latent_mse: f64,
    /// L_o, MSE of the reconstructed next proprioception.
    pub reconstruction_mse: f64,
    /// Mirror loss MSE(μ(M s), M μ(s)) (unweighted; 0 when off).
    pub mirror: f64,
    /// Σ KL(π_old ‖ π) over the samples.
    pub kl_sum: f64,
    /// Samples whose ratio left [1 − ε, 1 + ε].
    pub clipped_count: f64,
    /// Σ ‖z_l‖.
    pub latent_norm_sum: f64,
    /// Σ ‖ẑ‖ / ‖z_l‖.
    pub latent_norm_ratio_sum: f64,
    /// Σ cos(ẑ, z_l).
    pub latent_cosine_sum: f64,
    /// Samples seen.
    pub samples: f64,
}

impl std::ops::AddAssign for LossTerms {
    fn add_assign(&mut self, o: Self) {
        self.total += o.total;
        self.surrogate += o.surrogate;
        self.value += o.value;
        self.entropy += o.entropy;
        self.collision_bce += o.collision_bce;
        self.velocity_mse += o.velocity_mse;
        self.latent_mse += o.latent_mse;
        self.reconstruction_mse += o.reconstruction_mse;
        self.mirror += o.mirror;
        self.kl_sum += o.kl_sum;
        self.clipped_count += o.clipped_count;
        self.latent_norm_sum += o.latent_norm_sum;
        self.latent_norm_ratio_sum += o.latent_norm_ratio_sum;
        self.latent_cosine_sum += o.latent_cosine_sum;
        self.samples += o.samples;
    }
}

/// Caller-owned buffers of [`loss_and_gradient`] and [`critic_values`]: forward caches of
/// all seven networks, assembled inputs and gradient buffers. Grows on demand.
#[derive(Debug, Clone)]
pub struct LossWorkspace<T> {
    /// Forward caches per network, in [`Network::ALL`]'s order.
    networks: Vec<EncoderWorkspace<T>>,
    actor_input: Vec<T>,
    decoder_input: Vec<T>,
    feature_input: Vec<T>,
    critic_input: Vec<T>,
    estimate_grad: Vec<T>,
    mean_grad: Vec<T>,
    decoder_output_grad: Vec<T>,
    value_grad: Vec<T>,
    latent_grad: Vec<T>,
    actor_input_grad: Vec<T>,
    decoder_input_grad: Vec<T>,
    critic_input_grad: Vec<T>,
    feature_input_grad: Vec<T>,
    ground_grad: Vec<T>,
    space_grad: Vec<T>,
    scratch: BackwardScratch<T>,
    encoder_scratch: EncoderScratch<T>,
    /// Dense layers of the actor: where its output is in its cache.
    actor_layers: usize,
    capacity: usize,
}

impl<T: Scalar> LossWorkspace<T> {
    /// Buffers for chunks of up to `capacity` samples.
    pub fn new(layout: &PplLayout, capacity: usize) -> Self {
        let mut workspace = Self {
            networks: Network::ALL
                .iter()
                .map(|&n| EncoderWorkspace::new(layout.encoder(n), capacity))
                .collect(),
            actor_input: Vec::new(),
            decoder_input: Vec::new(),
            feature_input: Vec::new(),
            critic_input: Vec::new(),
            estimate_grad: Vec::new(),
            mean_grad: Vec::new(),
            decoder_output_grad: Vec::new(),
            value_grad: Vec::new(),
            latent_grad: Vec::new(),
            actor_input_grad: Vec::new(),
            decoder_input_grad: Vec::new(),
            critic_input_grad: Vec::new(),
            feature_input_grad: Vec::new(),
            ground_grad: Vec::new(),
            space_grad: Vec::new(),
            scratch: BackwardScratch::new(capacity, max_width(layout)),
            encoder_scratch: EncoderScratch::default(),
            actor_layers: layout.shape(Network::Actor).num_layers(),
            capacity: 0,
        };
        workspace.prepare(capacity);
        workspace
    }

    fn prepare(&mut self, len: usize) {
        if len <= self.capacity {
            return;
        }
        let grow = |buffer: &mut Vec<T>, width: usize| buffer.resize(len * width, T::ZERO);
        grow(&mut self.actor_input, ACTOR_INPUT_DIM);
        grow(&mut self.decoder_input, ESTIMATE_DIM);
        grow(
            &mut self.feature_input,
            GROUND_LATENT_DIM + SPACE_LATENT_DIM,
        );
        grow(&mut self.critic_input, CRITIC_INPUT_DIM);
        grow(&mut self.estimate_grad, ESTIMATE_DIM);
        grow(&mut self.mean_grad, NUM_JOINTS);
        grow(&mut self.decoder_output_grad, PROPRIO_DIM);
        grow(&mut self.value_grad, 1);
        grow(&mut self.latent_grad, LATENT_DIM);
        grow(&mut self.actor_input_grad, ACTOR_INPUT_DIM);
        grow(&mut self.decoder_input_grad, ESTIMATE_DIM);
        grow(&mut self.critic_input_grad, CRITIC_INPUT_DIM);
        grow(
            &mut self.feature_input_grad,
            GROUND_LATENT_DIM + SPACE_LATENT_DIM,
        );
        grow(&mut self.ground_grad, GROUND_LATENT_DIM);
        grow(&mut self.space_grad, SPACE_LATENT_DIM);
        self.capacity = len;
    }
}

impl<T: Scalar> LossWorkspace<T> {
    /// μ(s) of the last [`loss_and_gradient`] call's samples `[len, 12]`, as its actor pass
    /// left them (the backward pass reads, never writes, the forward caches): the mirror
    /// loss's target before mirroring.
    ///
    /// # Panics
    /// If `len` exceeds that call's samples (a programming error).
    pub fn action_means(&self, len: usize) -> &[T] {
        // The caches follow `Network::ALL`, the enum's order.
        let actor = self.networks[Network::Actor as usize].mlp();
        &actor.layer_output(self.actor_layers - 1, NUM_JOINTS)[..len * NUM_JOINTS]
    }
}

fn max_width(layout: &PplLayout) -> usize {
    Network::ALL
        .iter()
        .map(|&n| layout.encoder(n).max_width())
        .max()
        .unwrap_or(1)
}

/// Splits a flat gradient into the slices of the seven networks and log σ.
fn split_gradient<'g, T>(layout: &PplLayout, gradient: &'g mut [T]) -> Vec<&'g mut [T]> {
    let mut parts = Vec::with_capacity(Network::ALL.len() + 1);
    let mut rest = gradient;
    let mut consumed = 0;
    for network in Network::ALL {
        let range = layout.range(network);
        let (_, tail) = rest.split_at_mut(range.start - consumed);
        let (part, tail) = tail.split_at_mut(range.len());
        parts.push(part);
        rest = tail;
        consumed = range.end;
    }
    let range = layout.log_std_range();
    let (_, tail) = rest.split_at_mut(range.start - consumed);
    parts.push(&mut tail[..range.len()]);
    parts
}

/// Writes the critic input of `len` samples (privileged scaled per segment).
#[allow(clippy::too_many_arguments)]
fn assemble_critic_inputs<T: Scalar>(
    len: usize,
    proprio: &[T],
    privileged: &[T],
    ground_latent: &[T],
    space_latent: &[T],
    command: &[T],
    out: &mut [T],
) {
    let mut privileged_scaled = [T::ZERO; PRIVILEGED_DIM];
    for i in 0..len {
        let raw = &privileged[i * PRIVILEGED_DIM..][..PRIVILEGED_DIM];
        for segment in &PRIVILEGED_SEGMENTS {
            let scale = T::from_f32(segment.scale);
            for k in segment.range() {
                privileged_scaled[k] = raw[k] * scale;
            }
        }
        assemble_critic_input(
            &proprio[i * PROPRIO_DIM..][..PROPRIO_DIM],
            &privileged_scaled,
            &ground_latent[i * GROUND_LATENT_DIM..][..GROUND_LATENT_DIM],
            &space_latent[i * SPACE_LATENT_DIM..][..SPACE_LATENT_DIM],
            &command[i * COMMAND_DIM..][..COMMAND_DIM],
            &mut out[i * CRITIC_INPUT_DIM..][..CRITIC_INPUT_DIM],
        );
    }
}

/// V(s) of `len` samples into `values` (ground and space encoders, then the critic).
///
/// # Panics
/// If a slice length disagrees with `len` (a programming error).
#[allow(clippy::too_many_arguments)]
pub fn critic_values<T: Scalar>(
    networks: &PplNetworks<T>,
    len: usize,
    proprio: &[T],
    privileged: &[T],
    ground_scan: &[T],
    space_scan: &[T],
    command: &[T],
    workspace: &mut LossWorkspace<T>,
    values: &mut [T],
) {
    workspace.prepare(len);
    let layout = networks.layout();
    let [_, _, ground_ws, space_ws, _, _, critic_ws] = &mut workspace.networks[..] else {
        unreachable!("seven networks")
    };
    let critic_ws = critic_ws.mlp_mut();
    let ground = layout.encoder(Network::GroundEncoder).forward(
        networks.network(Network::GroundEncoder),
        ground_scan,
        len,
        ground_ws,
    );
    let space = layout.encoder(Network::SpaceEncoder).forward(
        networks.network(Network::SpaceEncoder),
        space_scan,
        len,
        space_ws,
    );
    let critic_input = &mut workspace.critic_input[..len * CRITIC_INPUT_DIM];
    assemble_critic_inputs(
        len,
        proprio,
        privileged,
        ground,
        space,
        command,
        critic_input,
    );
    let output = layout.shape(Network::Critic).forward(
        networks.network(Network::Critic),
        critic_input,
        len,
        critic_ws,
    );
    values[..len].copy_from_slice(output);
}

/// The acting policy's forward pass over `history`, `proprio`, `command` (`n` rows): the
/// estimator, the actor input `[o_p, command, v̂, sigmoid(ĉ), ẑ]` into `actor_input`, the
/// actor; returns (estimate `[n, 29]`, μ `[n, 12]`), held in the workspaces.
#[allow(clippy::too_many_arguments)]
fn policy_forward<'w, T: Scalar>(
    networks: &PplNetworks<T>,
    history: &[T],
    proprio: &[T],
    command: &[T],
    est_ws: &'w mut MlpWorkspace<T>,
    actor_ws: &'w mut MlpWorkspace<T>,
    actor_input: &mut [T],
) -> (&'w [T], &'w [T]) {
    let layout = networks.layout();
    let n = actor_input.len() / ACTOR_INPUT_DIM;
    let estimate = layout.shape(Network::Estimator).forward(
        networks.network(Network::Estimator),
        history,
        n,
        est_ws,
    );
    for i in 0..n {
        assemble_actor_input(
            &proprio[i * PROPRIO_DIM..][..PROPRIO_DIM],
            &command[i * COMMAND_DIM..][..COMMAND_DIM],
            &estimate[i * ESTIMATE_DIM..][..ESTIMATE_DIM],
            &mut actor_input[i * ACTOR_INPUT_DIM..][..ACTOR_INPUT_DIM],
        );
    }
    let means = layout.shape(Network::Actor).forward(
        networks.network(Network::Actor),
        actor_input,
        n,
        actor_ws,
    );
    (estimate, means)
}

/// What [`policy_backward`] back-propagates: the forward's inputs and the gradients at μ and,
/// where the decoder reads the estimate too, at its input.
struct PolicyBackward<'a, T> {
    history: &'a [T],
    actor_input: &'a [T],
    mean_grad: &'a [T],
    decoder_input_grad: Option<&'a [T]>,
}

/// Back-propagates the gradient at μ through the actor and, by the actor's input (plus the
/// decoder's, when given), through sigmoid(ĉ) into the estimator; `estimate_grad` holds the
/// estimate's own loss gradient on entry (zeros for none). Adds the parameter gradients to
/// `(estimator, actor)`.
fn policy_backward<T: Scalar>(
    networks: &PplNetworks<T>,
    pass: PolicyBackward<'_, T>,
    (est_ws, actor_ws): (&MlpWorkspace<T>, &MlpWorkspace<T>),
    actor_input_grad: &mut [T],
    estimate_grad: &mut [T],
    (est_grad, actor_grad): (&mut [T], &mut [T]),
    scratch: &mut BackwardScratch<T>,
) {
    let layout = networks.layout();
    mlp_backward(
        layout.shape(Network::Actor),
        networks.network(Network::Actor),
        pass.actor_input,
        actor_ws,
        pass.mean_grad,
        actor_grad,
        Some(actor_input_grad),
        scratch,
    );
    for (i, e_grad) in estimate_grad.chunks_exact_mut(ESTIMATE_DIM).enumerate() {
        let actor_row = &actor_input_grad[i * ACTOR_INPUT_DIM..][..ACTOR_INPUT_DIM];
        let from_actor = &actor_row[ACTOR_INPUT_ESTIMATE];
        let seen = &pass.actor_input[i * ACTOR_INPUT_DIM..][ACTOR_INPUT_ESTIMATE];
        let from_decoder = pass
            .decoder_input_grad
            .map(|grad| &grad[i * ESTIMATE_DIM..][..ESTIMATE_DIM]);
        for k in 0..ESTIMATE_DIM {
            let mut g = from_actor[k] + from_decoder.map_or(T::ZERO, |d| d[k]);
            if ESTIMATE_COLLISION_LOGITS.contains(&k) {
                g *= seen[k] * (T::ONE - seen[k]);
            }
            e_grad[k] += g;
        }
    }
    mlp_backward(
        layout.shape(Network::Estimator),
        networks.network(Network::Estimator),
        pass.history,
        est_ws,
        estimate_grad,
        est_grad,
        None,
        scratch,
    );
}

/// One sample of the clipped surrogate: the action taken, the policy's μ and log σ now, and
/// the behaviour policy's log-probability and the advantage.
struct SurrogateSample<'a, T> {
    action: &'a [T],
    mean: &'a [T],
    log_std: &'a [T],
    old_log_prob: T,
    advantage: T,
}

/// PPO's clipped surrogate for one sample, −min(A·r, A·clip(r, 1 ± ε)) with
/// r = π(a)/π_old(a) (Schulman et al. 2017, eq. 7): returns the loss and whether r left the
/// clip range (`low`, `high`) = 1 ± ε. Its gradient, −A·r·∇log π on the unclipped branch and 0 where clipping
/// binds, scaled by `weight` (1/M), is added at μ (`mean_grad`) and log σ (`log_std_grad`).
fn surrogate_term<T: Scalar>(
    sample: SurrogateSample<'_, T>,
    (low, high): (T, T),
    weight: T,
    mean_grad: &mut [T],
    log_std_grad: &mut [T; NUM_JOINTS],
) -> (T, bool) {
    let SurrogateSample {
        action,
        mean,
        log_std,
        old_log_prob,
        advantage,
    } = sample;
    let ratio = (gaussian_log_prob(action, mean, log_std) - old_log_prob).exp();
    let unclipped = -advantage * ratio;
    let clipped = -advantage * ratio.clamp_to(low, high);
    let loss = if unclipped >= clipped {
        accumulate_log_prob_gradient(
            action,
            mean,
            log_std,
            unclipped * weight,
            mean_grad,
            log_std_grad,
        );
        unclipped
    } else {
        clipped
    };
    (loss, ratio < low || ratio > high)
}

/// The value loss of one sample, (V − R)², or with `clip` = Some(ε) PPO's clipped form
/// max((V − R)², (V_old + clip(V − V_old, ±ε) − R)²): returns the loss and ∂loss/∂V.
fn value_term<T: Scalar>(value: T, target: T, old_value: T, clip: Option<T>) -> (T, T) {
    let two = T::from_f64(2.0);
    let error = value - target;
    let Some(clip) = clip else {
        return (error * error, two * error);
    };
    let change = value - old_value;
    let clipped_error = old_value + change.clamp_to(-clip, clip) - target;
    if error * error >= clipped_error * clipped_error {
        (error * error, two * error)
    } else if change.abs() < clip {
        (clipped_error * clipped_error, two * clipped_error)
    } else {
        (clipped_error * clipped_error, T::ZERO)
    }
}

/// L_c of eq. 7 for one sample: the binary cross-entropy of the collision logits against the
/// true collision states, Σ softplus(ĉ) − ĉ·c (summed; the caller averages). Its gradient,
/// `weight` · (sigmoid(ĉ) − c), is written into `grad`.
fn collision_term<T: Scalar>(logits: &[T], states: &[T], weight: T, grad: &mut [T]) -> T {
    let mut bce = T::ZERO;
    for ((g, &logit), &c) in grad.iter_mut().zip(logits).zip(states) {
        bce += logit.softplus() - logit * c;
        *g = weight * (logit.sigmoid() - c);
    }
    bce
}

/// A squared error of eq. 7 for one sample (L_v: v̂ against v; L_z: ẑ against z_l; L_o:
/// ô_{t+1} against o_{t+1}): returns Σ (x̂ − x)² (the caller averages) and writes its gradient,
/// `weight` · 2 (x̂ − x), into `grad`.
fn squared_error_term<T: Scalar>(estimate: &[T], target: &[T], weight: T, grad: &mut [T]) -> T {
    let two = T::from_f64(2.0);
    let mut sum = T::ZERO;
    for ((g, &x_hat), &x) in grad.iter_mut().zip(estimate).zip(target) {
        let d = x_hat - x;
        sum += d * d;
        *g = weight * two * d;
    }
    sum
}

/// How ẑ agrees with z_l in one sample (Fig. 6): |z_l|, |ẑ|/|z_l| and cos(ẑ, z_l), in f64.
struct LatentAgreement {
    norm_l: f64,
    norm_ratio: f64,
    cosine: f64,
}

impl LatentAgreement {
    fn of<T: Scalar>(z_hat: &[T], z_l: &[T]) -> Self {
        let (mut norm_hat, mut norm_l, mut dot) = (0.0, 0.0, 0.0);
        for (&a, &b) in z_hat.iter().zip(z_l) {
            let (a, b) = (a.to_f64(), b.to_f64());
            norm_hat += a * a;
            norm_l += b * b;
            dot += a * b;
        }
        let (norm_hat, norm_l) = (f64::sqrt(norm_hat), f64::sqrt(norm_l));
        Self {
            norm_l,
            norm_ratio: norm_hat / norm_l.max(1e-12),
            cosine: dot / (norm_hat * norm_l).max(1e-12),
        }
    }
}

/// The entropy bonus −c_H · mean H of the Gaussian policy (state-independent σ, so H is the
/// same for every sample): returns H and adds its gradient, −c_H · `fraction` per log σ_j
/// (∂H/∂log σ_j = 1; `fraction` is this chunk's share of the minibatch), to `log_std_grad`.
fn entropy_term<T: Scalar>(
    log_std: &[T],
    entropy_coef: T,
    fraction: T,
    log_std_grad: &mut [T; NUM_JOINTS],
) -> T {
    for g in log_std_grad.iter_mut() {
        *g -= entropy_coef * fraction;
    }
    gaussian_entropy(log_std)
}

/// Forward, loss and backward of one chunk: returns the chunk's loss terms and *adds* its
/// parameter gradient to `gradient` (flat, laid out as the networks' parameters).
///
/// `minibatch_size` is M, the size of the whole minibatch the chunk belongs to.
///
/// # Panics
/// If a slice length disagrees with `inputs.len` (a programming error).
pub fn loss_and_gradient<T: Scalar>(
    networks: &PplNetworks<T>,
    inputs: &MinibatchInputs<'_, T>,
    settings: &LossSettings,
    minibatch_size: usize,
    workspace: &mut LossWorkspace<T>,
    gradient: &mut [T],
) -> LossTerms {
    let n = inputs.len;
    workspace.prepare(n);
    let layout = networks.layout();
    let ws = workspace;
    let [est_ws, dec_ws, ground_ws, space_ws, feat_ws, actor_ws, critic_ws] = &mut ws.networks[..]
    else {
        unreachable!("seven networks")
    };
    let (est_ws, dec_ws, feat_ws, actor_ws, critic_ws) = (
        est_ws.mlp_mut(),
        dec_ws.mlp_mut(),
        feat_ws.mlp_mut(),
        actor_ws.mlp_mut(),
        critic_ws.mlp_mut(),
    );
    let shape = |network: Network| layout.shape(network);
    let params = |network: Network| networks.network(network);

    // ---- Forward: estimator → actor and decoder; encoders → feature encoder and critic.
    let actor_input = &mut ws.actor_input[..n * ACTOR_INPUT_DIM];
    let (estimate, means) = policy_forward(
        networks,
        inputs.history,
        inputs.proprio,
        inputs.command,
        est_ws,
        actor_ws,
        actor_input,
    );
    // The decoder sees the estimate as the actor does, [v̂, sigmoid(ĉ), ẑ].
    let decoder_input = &mut ws.decoder_input[..n * ESTIMATE_DIM];
    for (row, seen) in decoder_input
        .chunks_exact_mut(ESTIMATE_DIM)
        .zip(actor_input.chunks_exact(ACTOR_INPUT_DIM))
    {
        row.copy_from_slice(&seen[ACTOR_INPUT_ESTIMATE]);
    }
    let reconstruction =
        shape(Network::Decoder).forward(params(Network::Decoder), decoder_input, n, dec_ws);
    let ground = layout.encoder(Network::GroundEncoder).forward(
        params(Network::GroundEncoder),
        inputs.ground_scan,
        n,
        ground_ws,
    );
    let space = layout.encoder(Network::SpaceEncoder).forward(
        params(Network::SpaceEncoder),
        inputs.space_scan,
        n,
        space_ws,
    );
    let feature_input = &mut ws.feature_input[..n * (GROUND_LATENT_DIM + SPACE_LATENT_DIM)];
    for i in 0..n {
        let row = &mut feature_input[i * (GROUND_LATENT_DIM + SPACE_LATENT_DIM)..]
            [..GROUND_LATENT_DIM + SPACE_LATENT_DIM];
        row[..GROUND_LATENT_DIM]
            .copy_from_slice(&ground[i * GROUND_LATENT_DIM..][..GROUND_LATENT_DIM]);
        row[GROUND_LATENT_DIM..]
            .copy_from_slice(&space[i * SPACE_LATENT_DIM..][..SPACE_LATENT_DIM]);
    }
    let latent = shape(Network::FeatureEncoder).forward(
        params(Network::FeatureEncoder),
        feature_input,
        n,
        feat_ws,
    );
    let critic_input = &mut ws.critic_input[..n * CRITIC_INPUT_DIM];
    assemble_critic_inputs(
        n,
        inputs.proprio,
        inputs.privileged,
        ground,
        space,
        inputs.command,
        critic_input,
    );
    let values =
        shape(Network::Critic).forward(params(Network::Critic), critic_input, n, critic_ws);

    // ---- Loss terms and their gradients with respect to the network outputs.
    let mut parts = split_gradient(layout, gradient);
    let log_std = networks.log_std();
    let m = T::from_f64(minibatch_size as f64);
    let inv_m = T::ONE / m;
    let clip = T::from_f64(settings.clip);
    let (low, high) = (T::ONE - clip, T::ONE + clip);
    let value_coef = T::from_f64(settings.value_coef);
    let estimator_coef = T::from_f64(settings.estimator_coef);
    let collision_weight =
        estimator_coef / (T::from_f64(ESTIMATE_COLLISION_LOGITS.len() as f64) * m);
    let velocity_weight = estimator_coef / (T::from_f64(ESTIMATE_VELOCITY.len() as f64) * m);
    let latent_weight = estimator_coef * T::from_f64(settings.latent_loss_coef)
        / (T::from_f64(LATENT_DIM as f64) * m);
    let reconstruction_weight = estimator_coef / (T::from_f64(PROPRIO_DIM as f64) * m);
    let joint_latent = settings.feature_encoder_training == FeatureEncoderTraining::Joint;

    let mean_grad = &mut ws.mean_grad[..n * NUM_JOINTS];
    let estimate_grad = &mut ws.estimate_grad[..n * ESTIMATE_DIM];
    let decoder_output_grad = &mut ws.decoder_output_grad[..n * PROPRIO_DIM];
    let value_grad = &mut ws.value_grad[..n];
    let latent_grad = &mut ws.latent_grad[..n * LATENT_DIM];
    mean_grad.fill(T::ZERO);
    let mut log_std_grad = [T::ZERO; NUM_JOINTS];
    let mut terms = LossTerms {
        samples: n as f64,
        ..LossTerms::default()
    };
    let (mut surrogate, mut value_loss) = (T::ZERO, T::ZERO);
    let (mut bce, mut velocity_se, mut latent_se, mut reconstruction_se) =
        (T::ZERO, T::ZERO, T::ZERO, T::ZERO);
    for i in 0..n {
        let action = &inputs.actions[i * NUM_JOINTS..][..NUM_JOINTS];
        let mean = &means[i * NUM_JOINTS..][..NUM_JOINTS];
        let (loss, clipped) = surrogate_term(
            SurrogateSample {
                action,
                mean,
                log_std,
                old_log_prob: inputs.old_log_probs[i],
                advantage: inputs.advantages[i],
            },
            (low, high),
            inv_m,
            &mut mean_grad[i * NUM_JOINTS..][..NUM_JOINTS],
            &mut log_std_grad,
        );
        surrogate += loss;
        if clipped {
            terms.clipped_count += 1.0;
        }
        terms.kl_sum += gaussian_kl(
            &inputs.old_action_means[i * NUM_JOINTS..][..NUM_JOINTS],
            &inputs.old_action_stds[i * NUM_JOINTS..][..NUM_JOINTS],
            mean,
            log_std,
        )
        .to_f64();

        let (loss, d_value) = value_term(
            values[i],
            inputs.returns[i],
            inputs.old_values[i],
            settings.clip_value_loss.then_some(clip),
        );
        value_loss += loss;
        value_grad[i] = value_coef * d_value * inv_m;

        let e = &estimate[i * ESTIMATE_DIM..][..ESTIMATE_DIM];
        let privileged = &inputs.privileged[i * PRIVILEGED_DIM..][..PRIVILEGED_DIM];
        let e_grad = &mut estimate_grad[i * ESTIMATE_DIM..][..ESTIMATE_DIM];
        if settings.collision_estimator {
            bce += collision_term(
                &e[ESTIMATE_COLLISION_LOGITS],
                &privileged[PRIVILEGED_COLLISION],
                collision_weight,
                &mut e_grad[ESTIMATE_COLLISION_LOGITS],
            );
        } else {
            e_grad[ESTIMATE_COLLISION_LOGITS].fill(T::ZERO);
        }
        velocity_se += squared_error_term(
            &e[ESTIMATE_VELOCITY],
            &privileged[PRIVILEGED_BASE_LIN_VEL],
            velocity_weight,
            &mut e_grad[ESTIMATE_VELOCITY],
        );
        let z_l = &latent[i * LATENT_DIM..][..LATENT_DIM];
        let l_grad = &mut latent_grad[i * LATENT_DIM..][..LATENT_DIM];
        let e_latent_grad = &mut e_grad[ESTIMATE_LATENT];
        latent_se += squared_error_term(&e[ESTIMATE_LATENT], z_l, latent_weight, e_latent_grad);
        // L_z's gradient at z_l is the negative of ẑ's; it reaches the feature encoder only
        // when it trains jointly.
        for (l, &g) in l_grad.iter_mut().zip(e_latent_grad.iter()) {
            *l = if joint_latent { -g } else { T::ZERO };
        }
        let agreement = LatentAgreement::of(&e[ESTIMATE_LATENT], z_l);
        terms.latent_norm_sum += agreement.norm_l;
        terms.latent_norm_ratio_sum += agreement.norm_ratio;
        terms.latent_cosine_sum += agreement.cosine;
        reconstruction_se += squared_error_term(
            &reconstruction[i * PROPRIO_DIM..][..PROPRIO_DIM],
            &inputs.next_proprio[i * PROPRIO_DIM..][..PROPRIO_DIM],
            reconstruction_weight,
            &mut decoder_output_grad[i * PROPRIO_DIM..][..PROPRIO_DIM],
        );
    }
    let entropy = entropy_term(
        log_std,
        T::from_f64(settings.entropy_coef),
        T::from_f64(n as f64) * inv_m,
        &mut log_std_grad,
    );
    for (total, g) in parts[Network::ALL.len()].iter_mut().zip(&log_std_grad) {
        *total += *g;
    }
    let inv_m64 = 1.0 / minibatch_size as f64;
    terms.surrogate = surrogate.to_f64() * inv_m64;
    terms.value = value_loss.to_f64() * inv_m64;
    terms.entropy = entropy.to_f64() * n as f64 * inv_m64;
    terms.collision_bce = bce.to_f64() * inv_m64 / ESTIMATE_COLLISION_LOGITS.len() as f64;
    terms.velocity_mse = velocity_se.to_f64() * inv_m64 / ESTIMATE_VELOCITY.len() as f64;
    terms.latent_mse = latent_se.to_f64() * inv_m64 / LATENT_DIM as f64;
    terms.reconstruction_mse = reconstruction_se.to_f64() * inv_m64 / PROPRIO_DIM as f64;
    terms.total = terms.surrogate + settings.value_coef * terms.value
        - settings.entropy_coef * terms.entropy
        + settings.estimator_coef
            * (terms.collision_bce
                + terms.velocity_mse
                + settings.latent_loss_coef * terms.latent_mse
                + terms.reconstruction_mse);

    // ---- Backward: actor and decoder into the estimate, estimator; critic and feature
    // encoder into z_g and z_o, ground and space encoders.
    let [est_grad, dec_grad, ground_grad_p, space_grad_p, feat_grad, actor_grad, critic_grad, _] =
        &mut parts[..]
    else {
        unreachable!("eight parameter groups")
    };
    let scratch = &mut ws.scratch;
    let encoder_scratch = &mut ws.encoder_scratch;
    let decoder_input_grad = &mut ws.decoder_input_grad[..n * ESTIMATE_DIM];
    mlp_backward(
        shape(Network::Decoder),
        params(Network::Decoder),
        decoder_input,
        dec_ws,
        decoder_output_grad,
        dec_grad,
        Some(decoder_input_grad),
        scratch,
    );
    policy_backward(
        networks,
        PolicyBackward {
            history: inputs.history,
            actor_input,
            mean_grad,
            decoder_input_grad: Some(decoder_input_grad),
        },
        (est_ws, actor_ws),
        &mut ws.actor_input_grad[..n * ACTOR_INPUT_DIM],
        estimate_grad,
        (est_grad, actor_grad),
        scratch,
    );

    let critic_input_grad = &mut ws.critic_input_grad[..n * CRITIC_INPUT_DIM];
    mlp_backward(
        shape(Network::Critic),
        params(Network::Critic),
        critic_input,
        critic_ws,
        value_grad,
        critic_grad,
        Some(critic_input_grad),
        scratch,
    );
    let ground_grad = &mut ws.ground_grad[..n * GROUND_LATENT_DIM];
    let space_grad = &mut ws.space_grad[..n * SPACE_LATENT_DIM];
    for i in 0..n {
        let row = &critic_input_grad[i * CRITIC_INPUT_DIM..][..CRITIC_INPUT_DIM];
        ground_grad[i * GROUND_LATENT_DIM..][..GROUND_LATENT_DIM]
            .copy_from_slice(&row[critic_input::GROUND_LATENT]);
        space_grad[i * SPACE_LATENT_DIM..][..SPACE_LATENT_DIM]
            .copy_from_slice(&row[critic_input::SPACE_LATENT]);
    }
    if joint_latent {
        let width = GROUND_LATENT_DIM + SPACE_LATENT_DIM;
        let feature_input_grad = &mut ws.feature_input_grad[..n * width];
        mlp_backward(
            shape(Network::FeatureEncoder),
            params(Network::FeatureEncoder),
            feature_input,
            feat_ws,
            latent_grad,
            feat_grad,
            Some(feature_input_grad),
            scratch,
        );
        for i in 0..n {
            let row = &feature_input_grad[i * width..][..width];
            for (g, &f) in ground_grad[i * GROUND_LATENT_DIM..][..GROUND_LATENT_DIM]
                .iter_mut()
                .zip(&row[..GROUND_LATENT_DIM])
            {
                *g += f;
            }
            for (g, &f) in space_grad[i * SPACE_LATENT_DIM..][..SPACE_LATENT_DIM]
                .iter_mut()
                .zip(&row[GROUND_LATENT_DIM..])
            {
                *g += f;
            }
        }
    }
    encoder_backward(
        layout.encoder(Network::GroundEncoder),
        params(Network::GroundEncoder),
        inputs.ground_scan,
        ground_ws,
        ground_grad,
        ground_grad_p,
        scratch,
        encoder_scratch,
    );
    encoder_backward(
        layout.encoder(Network::SpaceEncoder),
        params(Network::SpaceEncoder),
        inputs.space_scan,
        space_ws,
        space_grad,
        space_grad_p,
        scratch,
        encoder_scratch,
    );
    debug_assert_eq!(inputs.history.len(), n * HISTORY_DIM);
    debug_assert_eq!(
        inputs.ground_scan.len(),
        n * layout.encoder(Network::GroundEncoder).input_dim()
    );
    terms
}

/// The mirrored states of one chunk and the mirror loss's target, row-major, `len` samples:
/// M o_H, M o_p and M c (normalised like the batch), and M μ(s) from the unmirrored pass.
#[derive(Debug, Clone, Copy)]
pub struct MirrorInputs<'a, T> {
    /// Samples.
    pub len: usize,
    /// M o_H `[len, 210]`.
    pub history: &'a [T],
    /// M o_p `[len, 42]`.
    pub proprio: &'a [T],
    /// M command `[len, 3]`.
    pub command: &'a [T],
    /// M μ(s) `[len, 12]`, a constant of the loss.
    pub target_means: &'a [T],
}

/// The mirror loss of one chunk (Mittal et al., "Symmetry considerations for learning task
/// symmetric robot policies", ICRA 2024; rsl_rl's `use_mirror_loss`):
/// `coef · mean_i ‖μ(M s_i) − M μ(s_i)‖² / 12`, back-propagated through the actor and, by
/// its input, the estimator at the mirrored states (the policy is the composite
/// history → actions); M μ(s) is a constant. *Adds* its gradient to `gradient` and returns
/// the chunk's share of the unweighted minibatch MSE. Unlike symmetry augmentation it adds
/// no samples to PPO's surrogate, value loss or advantages.
///
/// # Panics
/// If a slice length disagrees with `inputs.len` (a programming error).
pub fn mirror_loss_and_gradient<T: Scalar>(
    networks: &PplNetworks<T>,
    inputs: &MirrorInputs<'_, T>,
    coef: f64,
    minibatch_size: usize,
    workspace: &mut LossWorkspace<T>,
    gradient: &mut [T],
) -> f64 {
    let n = inputs.len;
    workspace.prepare(n);
    let layout = networks.layout();
    let ws = workspace;
    let [est_ws, _, _, _, _, actor_ws, _] = &mut ws.networks[..] else {
        unreachable!("seven networks")
    };
    let (est_ws, actor_ws) = (est_ws.mlp_mut(), actor_ws.mlp_mut());
    let actor_input = &mut ws.actor_input[..n * ACTOR_INPUT_DIM];
    let (_, means) = policy_forward(
        networks,
        inputs.history,
        inputs.proprio,
        inputs.command,
        est_ws,
        actor_ws,
        actor_input,
    );
    let weight = T::from_f64(2.0 * coef / (NUM_JOINTS as f64 * minibatch_size as f64));
    let mean_grad = &mut ws.mean_grad[..n * NUM_JOINTS];
    let mut squared_error = T::ZERO;
    for ((g, &mean), &target) in mean_grad
        .iter_mut()
        .zip(means.iter())
        .zip(inputs.target_means)
    {
        let d = mean - target;
        squared_error += d * d;
        *g = weight * d;
    }
    let mut parts = split_gradient(layout, gradient);
    let [est_grad, _, _, _, _, actor_grad, _, _] = &mut parts[..] else {
        unreachable!("eight parameter groups")
    };
    let estimate_grad = &mut ws.estimate_grad[..n * ESTIMATE_DIM];
    estimate_grad.fill(T::ZERO);
    policy_backward(
        networks,
        PolicyBackward {
            history: inputs.history,
            actor_input,
            mean_grad,
            decoder_input_grad: None,
        },
        (est_ws, actor_ws),
        &mut ws.actor_input_grad[..n * ACTOR_INPUT_DIM],
        estimate_grad,
        (est_grad, actor_grad),
        &mut ws.scratch,
    );
    debug_assert_eq!(inputs.target_means.len(), n * NUM_JOINTS);
    squared_error.to_f64() / (NUM_JOINTS as f64 * minibatch_size as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::{NetworkConfig, PrivilegedView, TerrainEncoder};
    use common::nn::{EncoderShape, POLAR_SCAN_DIMS};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Owned f64 inputs for a tiny problem.
    struct Data {
        len: usize,
        fields: Vec<Vec<f64>>,
    }

    impl Data {
        fn random(networks: &PplNetworks<f64>, len: usize, rng: &mut ChaCha8Rng) -> Self {
            let mut uniform = |count: usize, low: f64, high: f64| -> Vec<f64> {
                (0..count).map(|_| rng.random_range(low..high)).collect()
            };
            let history = uniform(len * HISTORY_DIM, -1.0, 1.0);
            let proprio = history[..]
                .chunks(HISTORY_DIM)
                .flat_map(|h| h[HISTORY_DIM - PROPRIO_DIM..].to_vec())
                .collect();
            let command = uniform(len * COMMAND_DIM, -1.0, 1.0);
            let mut privileged = uniform(len * PRIVILEGED_DIM, -1.0, 1.0);
            for (i, value) in privileged.iter_mut().enumerate() {
                if PRIVILEGED_COLLISION.contains(&(i % PRIVILEGED_DIM)) {
                    *value = if *value > 0.0 { 1.0 } else { 0.0 };
                }
            }
            let (ground_dim, space_dim) = networks.layout().scan_dims();
            let ground_scan = uniform(len * ground_dim, 0.0, 1.0);
            let space_scan = uniform(len * space_dim, 0.0, 1.0);
            let actions = uniform(len * NUM_JOINTS, -1.5, 1.5);
            let old_action_means = uniform(len * NUM_JOINTS, -0.5, 0.5);
            let old_action_stds = uniform(len * NUM_JOINTS, 0.6, 1.4);
            let advantages = uniform(len, -2.0, 2.0);
            let returns = uniform(len, -1.0, 1.0);
            let next_proprio = uniform(len * PROPRIO_DIM, -1.0, 1.0);
            // Old log-probs and values spread around the current ones so that both clipping
            // branches of the surrogate and of the value loss occur.
            let mut data = Self {
                len,
                fields: vec![
                    history,
                    proprio,
                    command,
                    privileged,
                    ground_scan,
                    space_scan,
                    actions,
                    vec![0.0; len],
                    old_action_means,
                    old_action_stds,
                    advantages,
                    returns,
                    vec![0.0; len],
                    next_proprio,
                ],
            };
            let mut workspace = LossWorkspace::new(networks.layout(), len);
            let mut values = vec![0.0; len];
            {
                let inputs = data.inputs();
                critic_values(
                    networks,
                    len,
                    inputs.proprio,
                    inputs.privileged,
                    inputs.ground_scan,
                    inputs.space_scan,
                    inputs.command,
                    &mut workspace,
                    &mut values,
                );
            }
            let log_probs: Vec<f64> = {
                let inputs = data.inputs();
                let mut est_ws =
                    MlpWorkspace::new(networks.layout().shape(Network::Estimator), len);
                let estimate = networks
                    .layout()
                    .shape(Network::Estimator)
                    .forward(
                        networks.network(Network::Estimator),
                        inputs.history,
                        len,
                        &mut est_ws,
                    )
                    .to_vec();
                let mut actor_input = vec![0.0; len * ACTOR_INPUT_DIM];
                for i in 0..len {
                    assemble_actor_input(
                        &inputs.proprio[i * PROPRIO_DIM..][..PROPRIO_DIM],
                        &inputs.command[i * 3..][..3],
                        &estimate[i * ESTIMATE_DIM..][..ESTIMATE_DIM],
                        &mut actor_input[i * ACTOR_INPUT_DIM..][..ACTOR_INPUT_DIM],
                    );
                }
                let mut actor_ws = MlpWorkspace::new(networks.layout().shape(Network::Actor), len);
                let means = networks
                    .layout()
                    .shape(Network::Actor)
                    .forward(
                        networks.network(Network::Actor),
                        &actor_input,
                        len,
                        &mut actor_ws,
                    )
                    .to_vec();
                (0..len)
                    .map(|i| {
                        gaussian_log_prob(
                            &inputs.actions[i * 12..][..12],
                            &means[i * 12..][..12],
                            networks.log_std(),
                        )
                    })
                    .collect()
            };
            let shifts = [-0.5, -0.1, 0.05, 0.4, 0.0, -0.3, 0.1, 0.6];
            for i in 0..len {
                data.fields[7][i] = log_probs[i] + shifts[i % shifts.len()];
                data.fields[12][i] = values[i] + [0.5, -0.05, -0.4, 0.1][i % 4];
            }
            data
        }

        fn inputs(&self) -> MinibatchInputs<'_, f64> {
            MinibatchInputs::from_fields(&self.fields, self.len)
        }
    }

    fn tiny_config() -> NetworkConfig {
        NetworkConfig {
            proprio_encoder_hidden: vec![8],
            proprio_decoder_hidden: vec![5],
            ground_encoder_hidden: vec![4],
            space_encoder_hidden: vec![4],
            feature_encoder_hidden: vec![6],
            actor_hidden: vec![8, 6],
            critic_hidden: vec![5],
            ..NetworkConfig::default()
        }
    }

    fn settings(
        feature_encoder_training: FeatureEncoderTraining,
        clip_value_loss: bool,
    ) -> LossSettings {
        LossSettings {
            clip: 0.2,
            clip_value_loss,
            value_coef: 1.0,
            entropy_coef: 0.01,
            estimator_coef: 1.0,
            // Not 1, so that the check sees the weight.
            latent_loss_coef: 3.0,
            feature_encoder_training,
            collision_estimator: true,
        }
    }

    /// The mirror loss's gradient (actor and, through its input, the estimator) against
    /// central differences; every other network gets none.
    #[test]
    fn mirror_loss_gradient_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let mut networks: PplNetworks<f64> = PplNetworks::new(&tiny_config(), 0.8, &mut rng);
        networks.parameters_mut().iter_mut().for_each(|p| *p *= 2.5);
        let (len, minibatch, coef) = (8, 11, 0.7);
        // Any states and targets will do: the gradient does not depend on them being mirrors.
        let data = Data::random(&networks, len, &mut rng);
        let target: Vec<f64> = (0..len * NUM_JOINTS)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let inputs = MirrorInputs {
            len,
            history: &data.fields[0],
            proprio: &data.fields[1],
            command: &data.fields[2],
            target_means: &target,
        };
        let mut workspace = LossWorkspace::new(networks.layout(), len);
        let mut gradient = vec![0.0; networks.parameters().len()];
        let loss = mirror_loss_and_gradient(
            &networks,
            &inputs,
            coef,
            minibatch,
            &mut workspace,
            &mut gradient,
        );
        assert!(loss > 0.0);
        let layout = networks.layout().clone();
        let estimator = layout.range(Network::Estimator);
        let actor = layout.range(Network::Actor);
        for (index, g) in gradient.iter().enumerate() {
            if !estimator.contains(&index) && !actor.contains(&index) {
                assert_eq!(*g, 0.0, "parameter {index} outside the actor and estimator");
            }
        }
        let mut indices: Vec<usize> = (0..60)
            .map(|_| rng.random_range(estimator.clone()))
            .collect();
        indices.extend((0..60).map(|_| rng.random_range(actor.clone())));
        let shape = layout.shape(Network::Actor);
        indices.extend(
            shape
                .bias_range(shape.num_layers() - 1)
                .map(|i| i + actor.start),
        );
        let h = 1e-6;
        let mut scratch = vec![0.0; gradient.len()];
        for &index in &indices {
            let saved = networks.parameters()[index];
            let mut at = |value: f64, networks: &mut PplNetworks<f64>| {
                networks.parameters_mut()[index] = value;
                coef * mirror_loss_and_gradient(
                    networks,
                    &inputs,
                    coef,
                    minibatch,
                    &mut workspace,
                    &mut scratch,
                )
            };
            let numeric = (at(saved + h, &mut networks) - at(saved - h, &mut networks)) / (2.0 * h);
            networks.parameters_mut()[index] = saved;
            assert!(
                (numeric - gradient[index]).abs() < 1e-7 + 1e-5 * numeric.abs(),
                "parameter {index}: numeric {numeric:e}, analytic {:e}",
                gradient[index]
            );
        }
    }

    /// With the policy's own means as the target and the unmirrored states, the mirror loss
    /// and its gradient vanish: the target buffer holds μ(s) of the last composite pass.
    #[test]
    fn the_mirror_loss_of_a_policy_against_itself_is_zero() {
        let mut rng = ChaCha8Rng::seed_from_u64(32);
        let networks: PplNetworks<f64> = PplNetworks::new(&tiny_config(), 0.8, &mut rng);
        let len = 6;
        let data = Data::random(&networks, len, &mut rng);
        let mut workspace = LossWorkspace::new(networks.layout(), len);
        let mut gradient = vec![0.0; networks.parameters().len()];
        loss_and_gradient(
            &networks,
            &data.inputs(),
            &settings(FeatureEncoderTraining::Joint, true),
            len,
            &mut workspace,
            &mut gradient,
        );
        let target = workspace.action_means(len).to_vec();
        let inputs = MirrorInputs {
            len,
            history: &data.fields[0],
            proprio: &data.fields[1],
            command: &data.fields[2],
            target_means: &target,
        };
        let mut mirror_gradient = vec![0.0; gradient.len()];
        let loss = mirror_loss_and_gradient(
            &networks,
            &inputs,
            1.0,
            len,
            &mut workspace,
            &mut mirror_gradient,
        );
        assert_eq!(loss, 0.0);
        assert!(mirror_gradient.iter().all(|&g| g == 0.0));
    }

    /// Checks the analytic gradient of the networks in `checked` against central differences
    /// of the total loss.
    fn check_composite_gradient(settings: LossSettings, seed: u64, checked: &[Network]) {
        check_composite_gradient_of_view(settings, seed, checked, POLAR_SCAN_DIMS);
    }

    /// [`check_composite_gradient`] with encoders that take `scan_dims` (a privileged view's).
    fn check_composite_gradient_of_view(
        settings: LossSettings,
        seed: u64,
        checked: &[Network],
        scan_dims: (usize, usize),
    ) {
        check_composite_gradient_of_layout(
            settings,
            seed,
            checked,
            PplLayout::with_scan_dims(&tiny_config(), scan_dims),
        );
    }

    /// The range, in the flat vector, of `network`'s output bias (where each loss term enters):
    /// its last layer's, a PointNet's or a CNN's head's.
    fn output_bias_range(layout: &PplLayout, network: Network) -> std::ops::Range<usize> {
        let (mlp, within) = layout.encoder(network).output_mlp();
        let offset = layout.range(network).start + within;
        let range = mlp.bias_range(mlp.num_layers() - 1);
        range.start + offset..range.end + offset
    }

    /// [`check_composite_gradient`] for the networks of `layout`.
    fn check_composite_gradient_of_layout(
        settings: LossSettings,
        seed: u64,
        checked: &[Network],
        layout: PplLayout,
    ) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut networks: PplNetworks<f64> = PplNetworks::with_layout(layout, 0.8, &mut rng);
        // Larger weights than the default init, so ELUs sit on both sides of zero and the
        // latents are not negligible.
        networks.parameters_mut().iter_mut().for_each(|p| *p *= 2.5);
        let len = 8;
        let minibatch = 11; // a chunk of a larger minibatch
        let data = Data::random(&networks, len, &mut rng);
        let mut workspace = LossWorkspace::new(networks.layout(), len);
        let mut gradient = vec![0.0; networks.parameters().len()];
        let terms = loss_and_gradient(
            &networks,
            &data.inputs(),
            &settings,
            minibatch,
            &mut workspace,
            &mut gradient,
        );
        assert!(
            terms.clipped_count >= 1.0,
            "a ratio must leave the clip range"
        );
        assert!(
            terms.clipped_count < len as f64,
            "a ratio must stay inside the clip range"
        );
        let layout = networks.layout().clone();
        let mut indices: Vec<usize> = layout.log_std_range().collect();
        for &network in checked {
            let range = layout.range(network);
            indices.extend((0..60).map(|_| rng.random_range(range.clone())));
            // Every bias of the output layer, where each loss term enters.
            indices.extend(output_bias_range(&layout, network));
            // Every parameter before a PointNet's or CNN's head: few among the head's.
            let (_, head_start) = layout.encoder(network).output_mlp();
            let start = layout.range(network).start;
            indices.extend((start..start + head_start).step_by(head_start.div_ceil(40).max(1)));
        }
        let h = 1e-6;
        let mut scratch = vec![0.0; gradient.len()];
        let mut max_error = 0.0_f64;
        for &index in &indices {
            let saved = networks.parameters()[index];
            networks.parameters_mut()[index] = saved + h;
            let plus = loss_and_gradient(
                &networks,
                &data.inputs(),
                &settings,
                minibatch,
                &mut workspace,
                &mut scratch,
            )
            .total;
            networks.parameters_mut()[index] = saved - h;
            let minus = loss_and_gradient(
                &networks,
                &data.inputs(),
                &settings,
                minibatch,
                &mut workspace,
                &mut scratch,
            )
            .total;
            networks.parameters_mut()[index] = saved;
            let numeric = (plus - minus) / (2.0 * h);
            let error = (numeric - gradient[index]).abs()
                / (1e-6 + numeric.abs().max(gradient[index].abs()));
            max_error = max_error.max(error.min((numeric - gradient[index]).abs() * 1e4));
            assert!(
                (numeric - gradient[index]).abs() < 1e-7 + 1e-5 * numeric.abs(),
                "parameter {index}: numeric {numeric:e}, analytic {:e}",
                gradient[index]
            );
        }
        assert!(max_error < 1e-3);
    }

    /// bf16 GEMMs (issue 17, `ppo.precision = "bf16"`): the whole composite loss and its
    /// gradient with bf16 operands agree with f32 at the default widths (measured: relative
    /// error 3.3e-3, cosine 0.999995; allowed 1e-2 and 0.9999). Runs the portable
    /// kernel (bf16 numerics on any CPU), and the native one too where the CPU has it.
    #[test]
    fn bf16_gradient_of_the_composite_loss_agrees_with_f32() {
        use common::nn::matrix::{bf16_native, set_thread_gemm_mode, GemmMode};
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let networks64: PplNetworks<f64> =
            PplNetworks::new(&NetworkConfig::default(), 0.8, &mut rng);
        let len = 96;
        let data = Data::random(&networks64, len, &mut rng);
        let networks: PplNetworks<f32> = networks64.cast();
        let fields: Vec<Vec<f32>> = data
            .fields
            .iter()
            .map(|field| field.iter().map(|&v| v as f32).collect())
            .collect();
        let inputs = MinibatchInputs::from_fields(&fields, len);
        let settings = settings(FeatureEncoderTraining::Joint, true);
        let mut workspace = LossWorkspace::new(networks.layout(), len);
        let mut run = |mode: GemmMode| {
            set_thread_gemm_mode(mode);
            let mut gradient = vec![0.0_f32; networks.parameters().len()];
            let terms = loss_and_gradient(
                &networks,
                &inputs,
                &settings,
                len,
                &mut workspace,
                &mut gradient,
            );
            set_thread_gemm_mode(GemmMode::F32);
            (terms.total, gradient)
        };
        let (loss_f32, gradient_f32) = run(GemmMode::F32);
        let mut modes = vec![GemmMode::Bf16Portable];
        if bf16_native() {
            modes.push(GemmMode::Bf16);
        } else {
            eprintln!("native bf16 kernel skipped: this CPU has no bf16 instructions");
        }
        let norm = |g: &[f32]| g.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>().sqrt();
        for mode in modes {
            let (loss_bf16, gradient_bf16) = run(mode);
            let difference: Vec<f32> = gradient_bf16
                .iter()
                .zip(&gradient_f32)
                .map(|(a, b)| a - b)
                .collect();
            let relative_error = norm(&difference) / norm(&gradient_f32);
            let cosine = gradient_bf16
                .iter()
                .zip(&gradient_f32)
                .map(|(&a, &b)| f64::from(a) * f64::from(b))
                .sum::<f64>()
                / (norm(&gradient_bf16) * norm(&gradient_f32));
            let loss_error = (loss_bf16 - loss_f32).abs() / loss_f32.abs().max(1e-3);
            eprintln!(
                "{mode:?}: loss {loss_bf16:.6} vs f32 {loss_f32:.6}, gradient relative error \
                 {relative_error:.2e}, cosine {cosine:.6}"
            );
            assert!(
                loss_error < 5e-3,
                "{mode:?}: loss relative error {loss_error:e}"
            );
            assert!(
                relative_error < 1e-2 && cosine > 0.9999,
                "{mode:?}: gradient relative error {relative_error:e}, cosine {cosine}"
            );
        }
    }

    #[test]
    fn composite_loss_gradient_matches_finite_differences() {
        check_composite_gradient(
            settings(FeatureEncoderTraining::Joint, true),
            11,
            &Network::ALL,
        );
    }

    /// The variants' views through the same loss: Cartesian points (2160 + 2160) and the
    /// elevation map (187 + 0), whose space encoder has no input and is a learned constant.
    #[test]
    fn composite_loss_gradient_matches_finite_differences_for_every_view() {
        for (seed, view) in [
            (13, PrivilegedView::CartesianPointCloud),
            (14, PrivilegedView::ElevationMap),
        ] {
            check_composite_gradient_of_view(
                settings(FeatureEncoderTraining::Joint, true),
                seed,
                &Network::ALL,
                view.half_dims(),
            );
        }
    }

    /// w/o MLP: PointNet scan encoders (a per-point MLP shared by the points, a max pool, a
    /// head) through the same loss; the points are few (12 and 9) so that no finite-difference
    /// step moves a pooled maximum from one point to another.
    #[test]
    fn composite_loss_gradient_matches_finite_differences_with_point_net_encoders() {
        let config = NetworkConfig {
            terrain_encoder: TerrainEncoder::PointNet,
            point_mlp_hidden: vec![4],
            point_feature_dim: 5,
            ..tiny_config()
        };
        let layout = PplLayout::with_scan_dims(&config, (36, 27));
        for network in [Network::GroundEncoder, Network::SpaceEncoder] {
            assert!(matches!(layout.encoder(network), EncoderShape::PointNet(_)));
        }
        check_composite_gradient_of_layout(
            settings(FeatureEncoderTraining::Joint, true),
            17,
            &Network::ALL,
            layout,
        );
    }

    /// DIS: CNN scan encoders (convolutions shared by the four cameras' half images, a head)
    /// over the depth view's 512 + 512 values, through the same loss.
    #[test]
    fn composite_loss_gradient_matches_finite_differences_with_cnn_encoders() {
        let config = NetworkConfig {
            terrain_encoder: TerrainEncoder::Cnn,
            cnn_channels: vec![2, 2],
            cnn_strides: vec![1, 2],
            ..tiny_config()
        };
        let layout = PplLayout::with_scan_dims(&config, PrivilegedView::DepthImages.half_dims());
        for network in [Network::GroundEncoder, Network::SpaceEncoder] {
            assert!(matches!(layout.encoder(network), EncoderShape::Cnn(_)));
        }
        check_composite_gradient_of_layout(
            settings(FeatureEncoderTraining::Joint, true),
            18,
            &Network::ALL,
            layout,
        );
    }

    /// w/o CE and the baseline (`collision_estimator = false`): the loss has no L_c, and its
    /// gradient is still exact, the actor's and decoder's dependence on ĉ included (the
    /// trainer, not the loss, holds ĉ's parameters fixed).
    #[test]
    fn composite_loss_without_the_collision_estimator() {
        let no_collision = LossSettings {
            collision_estimator: false,
            ..settings(FeatureEncoderTraining::Joint, true)
        };
        check_composite_gradient(no_collision, 15, &Network::ALL);

        let mut rng = ChaCha8Rng::seed_from_u64(16);
        let networks: PplNetworks<f64> = PplNetworks::new(&tiny_config(), 0.8, &mut rng);
        let data = Data::random(&networks, 6, &mut rng);
        let mut workspace = LossWorkspace::new(networks.layout(), 6);
        let mut gradient = vec![0.0; networks.parameters().len()];
        let mut terms_of = |settings: &LossSettings| {
            loss_and_gradient(
                &networks,
                &data.inputs(),
                settings,
                6,
                &mut workspace,
                &mut gradient,
            )
        };
        let with = terms_of(&settings(FeatureEncoderTraining::Joint, true));
        let without = terms_of(&no_collision);
        assert!(with.collision_bce > 0.0);
        assert_eq!(without.collision_bce, 0.0);
        assert!(
            (with.total - without.total - with.collision_bce).abs() < 1e-12,
            "the totals differ by c_e · L_c and nothing else: {} against {}",
            with.total,
            without.total
        );
        assert_eq!(with.velocity_mse, without.velocity_mse);
        assert_eq!(with.surrogate, without.surrogate);
    }

    #[test]
    fn composite_gradient_with_detached_latent_and_plain_value_loss() {
        // With z_l detached the update is no longer the gradient of L for the networks
        // upstream of z_l; those are checked against the critic-only path below.
        let detached = settings(FeatureEncoderTraining::DetachTarget, false);
        check_composite_gradient(
            detached,
            12,
            &[
                Network::Estimator,
                Network::Decoder,
                Network::Actor,
                Network::Critic,
            ],
        );
        // Ground and space encoders then learn through the value loss alone: the same
        // gradient as the joint mode with the estimator loss switched off.
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let networks: PplNetworks<f64> = PplNetworks::new(&tiny_config(), 1.0, &mut rng);
        let data = Data::random(&networks, 5, &mut rng);
        let mut workspace = LossWorkspace::new(networks.layout(), 5);
        let mut detached_gradient = vec![0.0; networks.parameters().len()];
        loss_and_gradient(
            &networks,
            &data.inputs(),
            &detached,
            5,
            &mut workspace,
            &mut detached_gradient,
        );
        let critic_only = LossSettings {
            estimator_coef: 0.0,
            ..settings(FeatureEncoderTraining::Joint, false)
        };
        let mut critic_gradient = vec![0.0; networks.parameters().len()];
        loss_and_gradient(
            &networks,
            &data.inputs(),
            &critic_only,
            5,
            &mut workspace,
            &mut critic_gradient,
        );
        for network in [Network::GroundEncoder, Network::SpaceEncoder] {
            for i in networks.layout().range(network) {
                assert!(
                    (detached_gradient[i] - critic_gradient[i]).abs() < 1e-12,
                    "{network:?} {i}"
                );
            }
        }
    }

    #[test]
    fn detached_latent_leaves_the_feature_encoder_without_gradient() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let networks: PplNetworks<f64> = PplNetworks::new(&tiny_config(), 1.0, &mut rng);
        let data = Data::random(&networks, 4, &mut rng);
        let mut workspace = LossWorkspace::new(networks.layout(), 4);
        let range = networks.layout().range(Network::FeatureEncoder);
        for (mode, expect_zero) in [
            (FeatureEncoderTraining::DetachTarget, true),
            (FeatureEncoderTraining::Joint, false),
        ] {
            let mut gradient = vec![0.0; networks.parameters().len()];
            loss_and_gradient(
                &networks,
                &data.inputs(),
                &settings(mode, true),
                4,
                &mut workspace,
                &mut gradient,
            );
            let norm: f64 = gradient[range.clone()].iter().map(|g| g * g).sum();
            assert_eq!(norm == 0.0, expect_zero, "{mode:?}");
        }
    }

    #[test]
    fn surrogate_clipping_branches() {
        // One sample, one action dimension: check the surrogate and its μ-gradient for a
        // positive and a negative advantage inside and outside the clip range.
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let networks: PplNetworks<f64> = PplNetworks::new(&tiny_config(), 1.0, &mut rng);
        let base = Data::random(&networks, 1, &mut rng);
        let current_log_prob = base.fields[7][0] + 0.5; // shifts[0] = −0.5 was added
        let layout = networks.layout();
        let actor_bias =
            layout.range(Network::Actor).start + layout.shape(Network::Actor).bias_range(2).start;
        let cases = [
            // (advantage, log r, expect gradient, expected surrogate)
            (1.0, 0.1, true, -(0.1_f64).exp()),
            (1.0, 0.5, false, -1.2),
            (1.0, -0.5, true, -(-0.5_f64).exp()),
            (-1.0, 0.5, true, (0.5_f64).exp()),
            (-1.0, -0.5, false, 0.8),
        ];
        for (advantage, log_ratio, expect_gradient, expected) in cases {
            let mut data = Data {
                len: 1,
                fields: base.fields.clone(),
            };
            data.fields[10][0] = advantage;
            data.fields[7][0] = current_log_prob - log_ratio;
            let mut workspace = LossWorkspace::new(layout, 1);
            let mut gradient = vec![0.0; networks.parameters().len()];
            let no_value = LossSettings {
                value_coef: 0.0,
                entropy_coef: 0.0,
                estimator_coef: 0.0,
                ..settings(FeatureEncoderTraining::Joint, true)
            };
            let terms = loss_and_gradient(
                &networks,
                &data.inputs(),
                &no_value,
                1,
                &mut workspace,
                &mut gradient,
            );
            assert!(
                (terms.surrogate - expected).abs() < 1e-9,
                "A {advantage}, log r {log_ratio}: {}",
                terms.surrogate
            );
            let actor_gradient: f64 = gradient[actor_bias..actor_bias + 12]
                .iter()
                .map(|g| g.abs())
                .sum();
            assert_eq!(
                actor_gradient > 0.0,
                expect_gradient,
                "A {advantage}, log r {log_ratio}"
            );
            assert_eq!(
                terms.clipped_count,
                if log_ratio.abs() > 0.2_f64.ln_1p() {
                    1.0
                } else {
                    0.0
                }
            );
        }
    }
}
