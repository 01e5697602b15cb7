//! PPO with the PPL-Net estimator loss: the trainer the training loop drives.
//!
//! [`PplTrainer::update`] is one learning iteration in named steps, as rsl_rl's `PPO.update`:
//! 1. [`PplTrainer::evaluate_values`] — V(s_t) of every transition and V(s_T) per env with the
//!    current critic (the workers do not run the critic);
//! 2. [`PplTrainer::compute_returns`] — GAE with time-out bootstrapping, advantages
//!    normalised over the batch;
//! 3. epochs × minibatches of the composite loss ([`crate::losses`]): adaptive-KL learning
//!    rate, gradient-norm clipping, Adam; π_old of the ratio and the KL is the policy at the
//!    update's start ([`PplTrainer::reference_policy`]), not the acting one;
//! 4. statistics ([`UpdateStats`]) and the normaliser update.
//!
//! With `ppo.symmetry_augmentation` the batch is extended by its mirror image
//! ([`RolloutBatch::with_mirror_image`]) after step 2, as rsl_rl does: the mirrored half
//! takes its originals' advantages, returns, old values and log π_old, and step 3 runs on
//! both halves ([`PplTrainer::derive`]). With
//! `ppo.mirror_loss_coef` each minibatch chunk also pays the mirror loss
//! ([`crate::losses::mirror_loss_and_gradient`]) at its rows' mirror images.
//!
//! Threading: each minibatch is cut into chunks that a private rayon pool of `threads`
//! threads runs with single-threaded GEMMs, each thread into its own gradient buffer, summed
//! at the end. Chunks outnumber threads, so a core slowed by a neighbour (the local worker)
//! takes fewer chunks instead of stalling the other. The pool's threads run their GEMMs in
//! the mode `ppo.precision` names (f32, or bf16 operands with f32 sums:
//! [`common::nn::matrix::GemmMode`]); everything else the update does is f32.

use crate::buffer::{BatchError, RolloutBatch};
use crate::gae::{compute_gae, normalize_in_place};
use crate::losses::{
    critic_values, loss_and_gradient, mirror_loss_and_gradient, LossSettings, LossTerms,
    LossWorkspace, MinibatchInputs, MirrorInputs,
};
use crate::optim::{clip_gradient_norm, Adam, AdamState};
use common::config::{F32Kernels, NetworkConfig, PpoConfig, Precision};
use common::layout::{COMMAND_DIM, HISTORY_DIM, NUM_JOINTS, PRIVILEGED_DIM, PROPRIO_DIM};
use common::nn::matrix::{bf16_native, set_thread_gemm_mode, GemmMode};
use common::nn::{
    gaussian_log_prob, Network, PolicyNetworks, PolicyWorkspace, PplLayout, PplNetworks,
    ProprioNormalizer, WeightsError,
};
use common::symmetry::Mirror;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::sync::Mutex;
use std::time::Instant;

/// How the update uses the CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ComputeOptions {
    /// Threads of the trainer's pool. Default 2 (the two cores of the target machine).
    pub threads: usize,
    /// Chunks each minibatch is cut into, per thread. Default 2.
    pub chunks_per_thread: usize,
}

impl Default for ComputeOptions {
    fn default() -> Self {
        Self {
            threads: 2,
            chunks_per_thread: 2,
        }
    }
}

/// Errors of the trainer.
#[derive(Debug, thiserror::Error)]
pub enum TrainerError {
    /// The rollout is malformed.
    #[error(transparent)]
    Batch(#[from] BatchError),
    /// A checkpoint could not be read or written.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// A checkpoint's metadata is missing or invalid.
    #[error("checkpoint metadata `{key}`: {message}")]
    Checkpoint {
        /// The key.
        key: &'static str,
        /// What is wrong.
        message: String,
    },
    /// The thread pool could not be built.
    #[error("cannot start the trainer's thread pool: {0}")]
    ThreadPool(String),
    /// Networks to start from have another shape than the run's `[network]`.
    #[error(
        "the networks to start from do not match this run's [network] section and \
         sim.privileged_view: theirs {theirs}, this run's {ours} (--init-acting-only takes \
         only the acting networks, whatever the view)"
    )]
    NetworkMismatch {
        /// The source networks' config.
        theirs: String,
        /// This run's.
        ours: String,
    },
}

/// What one update did: every metric PPO users look at (CleanRL names in [`UpdateStats::metrics`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct UpdateStats {
    /// Iteration number after this update.
    pub iteration: u64,
    /// Transitions in the batch.
    pub samples: usize,
    /// Mean clipped surrogate loss over minibatches.
    pub policy_loss: f64,
    /// Mean value loss.
    pub value_loss: f64,
    /// Mean policy entropy.
    pub entropy: f64,
    /// Mean KL(π_old ‖ π) over minibatches (measured before each step).
    pub approx_kl: f64,
    /// Fraction of samples whose ratio left [1 − ε, 1 + ε].
    pub clip_fraction: f64,
    /// 1 − Var(R − V) / Var(R) of the values before the update.
    pub explained_variance: f64,
    /// Learning rate after the update.
    pub learning_rate: f64,
    /// L_c, collision BCE.
    pub collision_bce: f64,
    /// L_v, velocity MSE.
    pub velocity_mse: f64,
    /// L_z, latent MSE.
    pub latent_mse: f64,
    /// L_o, reconstruction MSE.
    pub reconstruction_mse: f64,
    /// Mirror loss MSE(μ(M s), M μ(s)) (unweighted; 0 when `ppo.mirror_loss_coef` is 0).
    pub mirror_loss: f64,
    /// Mean total loss.
    pub total_loss: f64,
    /// Mean gradient norm before clipping (over the steps taken).
    pub grad_norm: f64,
    /// Minibatch steps skipped because their gradient was not finite (NaN or ±∞): Adam did
    /// not step on them, so the networks and the optimiser state stay finite.
    pub skipped_steps: usize,
    /// Mean ‖z_l‖ (collapse watch, SPEC §4).
    pub latent_norm: f64,
    /// Mean ‖ẑ‖ / ‖z_l‖ (paper: 0.998).
    pub latent_norm_ratio: f64,
    /// Mean cos(ẑ, z_l) (paper: 0.998).
    pub latent_cosine: f64,
    /// Mean return target.
    pub mean_return: f64,
    /// Mean V(s_t) before the update.
    pub mean_value: f64,
    /// Mean action σ after the update.
    pub action_std: f64,
    /// Mean |log π_acting(a|s) − log π_old(a|s)| over the batch: how far the policy the
    /// workers acted with is from the update-start policy PPO's ratio starts from. Policy
    /// lag makes it grow; at lag 0 it is float noise, unless workers and learner disagree on
    /// what the policy is (e.g. one canonicalizes and the other does not).
    pub acting_log_prob_gap: f64,
    /// Wall time of the update, s.
    pub update_s: f64,
}

impl UpdateStats {
    /// The stats as namespaced metrics (`losses/…`, `charts/…`), CleanRL's names.
    pub fn metrics(&self) -> Vec<(&'static str, f64)> {
        vec![
            ("losses/policy_loss", self.policy_loss),
            ("losses/value_loss", self.value_loss),
            ("losses/entropy", self.entropy),
            ("losses/approx_kl", self.approx_kl),
            ("losses/clipfrac", self.clip_fraction),
            ("losses/explained_variance", self.explained_variance),
            ("losses/total_loss", self.total_loss),
            ("losses/grad_norm", self.grad_norm),
            ("losses/mirror_loss", self.mirror_loss),
            (
                "alarms/non_finite_gradient_steps",
                self.skipped_steps as f64,
            ),
            ("estimator/collision_bce", self.collision_bce),
            ("estimator/velocity_mse", self.velocity_mse),
            ("estimator/latent_mse", self.latent_mse),
            ("estimator/reconstruction_mse", self.reconstruction_mse),
            ("estimator/latent_norm", self.latent_norm),
            ("estimator/latent_norm_ratio", self.latent_norm_ratio),
            ("estimator/latent_cosine", self.latent_cosine),
            ("charts/learning_rate", self.learning_rate),
            ("charts/mean_return", self.mean_return),
            ("charts/mean_value", self.mean_value),
            ("charts/action_std", self.action_std),
            ("charts/acting_log_prob_gap", self.acting_log_prob_gap),
            ("perf/update_s", self.update_s),
        ]
    }
}

/// The learning-rate rule of rsl_rl's adaptive schedule: ÷1.5 when KL > 2·target, ×1.5 when
/// 0 < KL < target/2, clamped to the bounds; unchanged when the target is 0.
pub fn adapt_learning_rate(learning_rate: f64, kl: f64, config: &PpoConfig) -> f64 {
    let target = f64::from(config.desired_kl);
    if target <= 0.0 {
        return learning_rate;
    }
    let next = if kl > 2.0 * target {
        learning_rate / 1.5
    } else if kl > 0.0 && kl < 0.5 * target {
        learning_rate * 1.5
    } else {
        learning_rate
    };
    next.clamp(
        f64::from(config.min_learning_rate),
        f64::from(config.max_learning_rate),
    )
}

/// Buffers of one pool thread: gathered inputs and the loss workspace.
struct ChunkWorker {
    gathered: Vec<Vec<f32>>,
    /// M o_H, M o_p, M command of the gathered rows and the target M μ(s) (mirror loss).
    mirrored: [Vec<f32>; 4],
    workspace: LossWorkspace<f32>,
}

/// What one chunk of a minibatch produced. Kept per chunk, not per thread, and summed in
/// chunk order, so the update does not depend on which thread ran which chunk.
struct ChunkOutput {
    gradient: Vec<f32>,
    terms: LossTerms,
}

/// Fields of [`ChunkWorker::gathered`]: the 14 inputs of [`MinibatchInputs::from_fields`].
const GATHERED_FIELDS: usize = 14;

/// Widths of the fields of [`ChunkWorker::gathered`], in order, for a batch whose
/// privileged view has `(ground, space)` values per row.
fn gathered_widths((ground, space): (usize, usize)) -> [usize; GATHERED_FIELDS] {
    [
        HISTORY_DIM,
        PROPRIO_DIM,
        COMMAND_DIM,
        PRIVILEGED_DIM,
        ground,
        space,
        NUM_JOINTS,
        1,
        NUM_JOINTS,
        NUM_JOINTS,
        1,
        1,
        1,
        PROPRIO_DIM,
    ]
}

/// The arrays of [`Derived`], owned ([`PplTrainer::derive`]).
struct DerivedArrays {
    values: Vec<f32>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
    reference_log_probs: Vec<f32>,
    reference_means: Vec<f32>,
    reference_stds: Vec<f32>,
    /// [`UpdateStats::acting_log_prob_gap`] of the collected rows.
    acting_log_prob_gap: f64,
}

/// Per-transition arrays the update derives from the batch.
struct Derived<'a> {
    advantages: &'a [f32],
    returns: &'a [f32],
    values: &'a [f32],
    /// The policy at the start of this update (PPO's π_old): log π_old(a|s) of the batch
    /// actions for the ratio, and μ, σ for the KL that drives the adaptive learning rate.
    reference_log_probs: &'a [f32],
    reference_means: &'a [f32],
    reference_stds: &'a [f32],
}

impl ChunkWorker {
    fn gather(
        &mut self,
        batch: &RolloutBatch,
        derived: &Derived<'_>,
        indices: &[usize],
        normalizer: Option<&ProprioNormalizer>,
        mirror: Option<&Mirror>,
    ) {
        let sources: [&[f32]; GATHERED_FIELDS] = [
            &batch.history,
            &batch.proprio,
            &batch.command,
            &batch.privileged,
            &batch.ground_scan,
            &batch.space_scan,
            &batch.actions,
            derived.reference_log_probs,
            derived.reference_means,
            derived.reference_stds,
            derived.advantages,
            derived.returns,
            derived.values,
            &batch.next_proprio,
        ];
        for ((buffer, source), &width) in self
            .gathered
            .iter_mut()
            .zip(sources)
            .zip(&gathered_widths(batch.scan_dims))
        {
            buffer.resize(indices.len() * width, 0.0);
            // By offset, not `chunks_exact`: a field may be empty (the elevation map's space
            // half, width 0).
            for (row, &index) in indices.iter().enumerate() {
                buffer[row * width..][..width].copy_from_slice(&source[index * width..][..width]);
            }
        }
        // Mirrored before normalising: the normaliser's statistics need not be symmetric.
        if let Some(mirror) = mirror {
            let [history, proprio, command, _] = &mut self.mirrored;
            for (out, (permutation, source)) in [history, proprio, command].into_iter().zip([
                (&mirror.history, &self.gathered[0]),
                (&mirror.proprio, &self.gathered[1]),
                (&mirror.command, &self.gathered[2]),
            ]) {
                out.resize(source.len(), 0.0);
                permutation.apply_rows(source, out);
            }
            if let Some(normalizer) = normalizer {
                normalizer.normalize(&mut self.mirrored[0]);
                normalizer.normalize(&mut self.mirrored[1]);
            }
        }
        if let Some(normalizer) = normalizer {
            normalizer.normalize(&mut self.gathered[0]);
            normalizer.normalize(&mut self.gathered[1]);
        }
    }
}

/// PPO + PPL-Net trainer: networks, Adam state, learning rate, iteration, normaliser, RNG.
pub struct PplTrainer {
    config: PpoConfig,
    networks: PplNetworks<f32>,
    adam: Adam,
    adam_state: AdamState,
    learning_rate: f64,
    iteration: u64,
    rng: ChaCha8Rng,
    normalizer: Option<ProprioNormalizer>,
    compute: ComputeOptions,
    pool: rayon::ThreadPool,
    workers: Vec<Mutex<ChunkWorker>>,
    chunk_outputs: Vec<Mutex<ChunkOutput>>,
    gradient: Vec<f32>,
    mirror: Mirror,
}

impl std::fmt::Debug for PplTrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PplTrainer")
            .field("iteration", &self.iteration)
            .field("learning_rate", &self.learning_rate)
            .field("parameters", &self.networks.parameters().len())
            .finish_non_exhaustive()
    }
}

impl PplTrainer {
    /// Fresh networks (PyTorch init, seeded), zero Adam state, default compute options.
    ///
    /// # Errors
    /// [`TrainerError::ThreadPool`] if the pool cannot start.
    pub fn new(
        network: &NetworkConfig,
        config: &PpoConfig,
        seed: u64,
    ) -> Result<Self, TrainerError> {
        Self::with_compute(network, config, seed, ComputeOptions::default())
    }

    /// As [`PplTrainer::new`] with explicit compute options.
    ///
    /// # Errors
    /// [`TrainerError::ThreadPool`] if the pool cannot start.
    pub fn with_compute(
        network: &NetworkConfig,
        config: &PpoConfig,
        seed: u64,
        compute: ComputeOptions,
    ) -> Result<Self, TrainerError> {
        Self::with_layout(PplLayout::new(network), config, seed, compute)
    }

    /// As [`PplTrainer::with_compute`] with networks of `layout`: the run's hidden widths and
    /// the encoders of its privileged view ([`PplLayout::with_scan_dims`]).
    ///
    /// # Errors
    /// [`TrainerError::ThreadPool`] if the pool cannot start.
    pub fn with_layout(
        layout: PplLayout,
        config: &PpoConfig,
        seed: u64,
        compute: ComputeOptions,
    ) -> Result<Self, TrainerError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let networks =
            PplNetworks::with_layout(layout, f64::from(config.initial_action_std), &mut rng);
        let normalizer = config
            .observation_normalizer
            .then(ProprioNormalizer::default);
        Self::starting(config, networks, rng, normalizer, compute)
    }

    /// A fresh trainer whose networks, action σ and observation normaliser are `source`'s
    /// (warm start, e.g. crawl-space training from a flat-ground walker): Adam state,
    /// learning rate, iteration and random stream start anew as in [`PplTrainer::new`].
    ///
    /// # Errors
    /// [`TrainerError::NetworkMismatch`] when `source`'s network shapes are not `layout`'s
    /// (hidden widths or encoder inputs); [`TrainerError::ThreadPool`] if the pool cannot
    /// start.
    pub fn warm_started(
        layout: &PplLayout,
        config: &PpoConfig,
        seed: u64,
        source: &PplTrainer,
    ) -> Result<Self, TrainerError> {
        let theirs = source.networks.layout();
        if !theirs.config().same_widths(layout.config()) || theirs.scan_dims() != layout.scan_dims()
        {
            return Err(network_mismatch(theirs, layout));
        }
        let mut networks = source.networks.clone();
        networks.set_mirror_canonicalization(layout.config().mirror_canonicalization);
        Self::starting(
            config,
            networks,
            ChaCha8Rng::seed_from_u64(seed),
            source.normalizer.clone(),
            source.compute,
        )
    }

    /// As [`PplTrainer::warm_started`], taking only `source`'s acting networks (estimator,
    /// decoder, actor, log σ) and normaliser: the ground, space and feature encoders and
    /// the critic are freshly initialised for `layout`, whose encoders may take another
    /// privileged view than `source`'s. The paper's variants (Fig. 5A) start alike this way
    /// from one walker, PPL included.
    ///
    /// # Errors
    /// [`TrainerError::NetworkMismatch`] when the acting networks' widths differ (the
    /// others, and the scan encoders' kind, are `layout`'s own);
    /// [`TrainerError::ThreadPool`] if the pool cannot start.
    pub fn warm_started_acting(
        layout: &PplLayout,
        config: &PpoConfig,
        seed: u64,
        source: &PplTrainer,
    ) -> Result<Self, TrainerError> {
        let theirs = source.networks.layout();
        if ACTING_NETWORKS
            .iter()
            .any(|&network| theirs.shape(network) != layout.shape(network))
        {
            return Err(network_mismatch(theirs, layout));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut networks = PplNetworks::with_layout(
            layout.clone(),
            f64::from(config.initial_action_std),
            &mut rng,
        );
        for network in ACTING_NETWORKS {
            let ours = networks.layout().range(network);
            networks.parameters_mut()[ours].copy_from_slice(source.networks.network(network));
        }
        let log_std = networks.layout().log_std_range();
        networks.parameters_mut()[log_std].copy_from_slice(source.networks.log_std());
        Self::starting(
            config,
            networks,
            rng,
            source.normalizer.clone(),
            source.compute,
        )
    }

    /// A trainer at iteration 0 with fresh Adam state and `config`'s learning rate: what a
    /// new run and a warm start share.
    fn starting(
        config: &PpoConfig,
        networks: PplNetworks<f32>,
        rng: ChaCha8Rng,
        normalizer: Option<ProprioNormalizer>,
        compute: ComputeOptions,
    ) -> Result<Self, TrainerError> {
        Self::from_parts(
            config,
            networks,
            AdamState::new(0),
            f64::from(config.learning_rate),
            0,
            rng,
            normalizer,
            compute,
        )
    }

    /// The parts a checkpoint stores.
    pub(crate) fn state_parts(
        &self,
    ) -> (
        &PplNetworks<f32>,
        &AdamState,
        f64,
        u64,
        &ChaCha8Rng,
        Option<&ProprioNormalizer>,
    ) {
        (
            &self.networks,
            &self.adam_state,
            self.learning_rate,
            self.iteration,
            &self.rng,
            self.normalizer.as_ref(),
        )
    }

    /// A trainer from stored parts (a checkpoint).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn from_parts(
        config: &PpoConfig,
        mut networks: PplNetworks<f32>,
        adam_state: AdamState,
        learning_rate: f64,
        iteration: u64,
        rng: ChaCha8Rng,
        normalizer: Option<ProprioNormalizer>,
        compute: ComputeOptions,
    ) -> Result<Self, TrainerError> {
        let threads = compute.threads.max(1);
        // bf16 where the CPU has bf16 instructions; f32 otherwise, on the kernels asked for.
        let gemm_mode = match (config.precision, config.f32_kernels) {
            (Precision::Bf16, _) if bf16_native() => GemmMode::Bf16,
            (_, F32Kernels::Faer) => GemmMode::F32Faer,
            (_, F32Kernels::Auto) => GemmMode::F32,
        };
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("ppo-{i}"))
            .start_handler(move |_| set_thread_gemm_mode(gemm_mode))
            .build()
            .map_err(|e| TrainerError::ThreadPool(e.to_string()))?;
        let count = networks.parameters().len();
        let mut adam_state = if adam_state.first_moment.len() == count {
            adam_state
        } else {
            AdamState::new(count)
        };
        if !config.collision_estimator {
            // w/o CE and the baseline: ĉ is out of the policy from the start, whatever the
            // networks were trained as, and Adam's moments there cannot move it.
            networks.remove_collision_estimate();
            for range in networks.layout().collision_estimate_ranges() {
                adam_state.first_moment[range.clone()].fill(0.0);
                adam_state.second_moment[range].fill(0.0);
            }
        }
        let workers = (0..threads)
            .map(|_| {
                Mutex::new(ChunkWorker {
                    gathered: vec![Vec::new(); GATHERED_FIELDS],
                    mirrored: Default::default(),
                    workspace: LossWorkspace::new(networks.layout(), 1),
                })
            })
            .collect();
        let chunk_outputs = (0..threads * compute.chunks_per_thread.max(1))
            .map(|_| {
                Mutex::new(ChunkOutput {
                    gradient: vec![0.0; count],
                    terms: LossTerms::default(),
                })
            })
            .collect();
        Ok(Self {
            config: config.clone(),
            networks,
            adam: Adam::default(),
            adam_state,
            learning_rate,
            iteration,
            rng,
            normalizer,
            compute: ComputeOptions { threads, ..compute },
            pool,
            workers,
            chunk_outputs,
            gradient: vec![0.0; count],
            mirror: Mirror::go2(),
        })
    }

    /// The PPO settings.
    pub fn config(&self) -> &PpoConfig {
        &self.config
    }

    /// Whether every parameter is finite: the condition for publishing or checkpointing.
    pub fn parameters_are_finite(&self) -> bool {
        self.networks.parameters().iter().all(|p| p.is_finite())
    }

    /// All networks (flat parameters inside).
    pub fn networks(&self) -> &PplNetworks<f32> {
        &self.networks
    }

    /// Current learning rate.
    pub fn learning_rate(&self) -> f64 {
        self.learning_rate
    }

    /// Updates done.
    pub fn iteration(&self) -> u64 {
        self.iteration
    }

    /// The observation normaliser, if enabled.
    pub fn normalizer(&self) -> Option<&ProprioNormalizer> {
        self.normalizer.as_ref()
    }

    /// The acting networks for workers and deploy.
    pub fn to_policy_networks(&self) -> PolicyNetworks {
        self.networks.to_policy_networks(self.normalizer.clone())
    }

    /// The weights message: safetensors bytes of the acting networks.
    ///
    /// # Errors
    /// Never for a consistent layout.
    pub fn policy_safetensors(&self) -> Result<Vec<u8>, WeightsError> {
        self.to_policy_networks().to_safetensors()
    }

    /// Runs `task(worker, chunk)` for every chunk on the pool, each on a free worker.
    fn run_chunks<F>(&self, chunks: usize, task: F)
    where
        F: Fn(&mut ChunkWorker, usize) + Sync,
    {
        let workers = &self.workers;
        self.pool.install(|| {
            (0..chunks).into_par_iter().for_each(|chunk| {
                // A pool thread runs one task at a time and there are as many workers as
                // threads, so a free one exists; fall back to waiting only if not.
                let mut guard = workers
                    .iter()
                    .find_map(|w| w.try_lock().ok())
                    .unwrap_or_else(|| lock(&workers[chunk % workers.len()]));
                task(&mut guard, chunk);
            });
        });
    }

    /// PPO's π_old for every transition of `batch`: the current (update-start) policy's
    /// log-probability of the batch action, action mean and σ. The batch's own values are the
    /// acting policy's, up to `max_policy_lag` versions older: a ratio against them starts
    /// clipped, and a KL against them counts the previous updates' steps too, holding the
    /// learning rate down. With a lag of 0 both coincide (the update starts where the
    /// workers acted); the lag itself is left uncorrected, as in asynchronous PPO setups that
    /// recompute π_old.
    pub fn reference_policy(&self, batch: &RolloutBatch) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let len = batch.len();
        let mut means = vec![0.0; len * NUM_JOINTS];
        let policy = self.to_policy_networks();
        let piece = 2048;
        let pieces = len.div_ceil(piece);
        let results: Vec<Mutex<Vec<f32>>> = (0..pieces).map(|_| Mutex::new(Vec::new())).collect();
        self.run_chunks(pieces, |_, p| {
            let start = p * piece;
            let n = piece.min(len - start);
            let mut workspace = PolicyWorkspace::new(&policy, n);
            let output = policy.forward(
                &batch.history[start * HISTORY_DIM..][..n * HISTORY_DIM],
                &batch.proprio[start * PROPRIO_DIM..][..n * PROPRIO_DIM],
                &batch.command[start * COMMAND_DIM..][..n * COMMAND_DIM],
                n,
                &mut workspace,
            );
            if let Ok(mut slot) = results[p].lock() {
                *slot = output.action_mean.to_vec();
            }
        });
        for (p, result) in results.into_iter().enumerate() {
            let piece_means = result
                .into_inner()
                .unwrap_or_else(|poisoned| poisoned.into_inner());
            means[p * piece * NUM_JOINTS..][..piece_means.len()].copy_from_slice(&piece_means);
        }
        let log_std = self.networks.log_std();
        let log_probs: Vec<f32> = batch
            .actions
            .chunks_exact(NUM_JOINTS)
            .zip(means.chunks_exact(NUM_JOINTS))
            .map(|(action, mean)| gaussian_log_prob(action, mean, log_std))
            .collect();
        let std: Vec<f32> = log_std.iter().map(|s| s.exp()).collect();
        let stds = std.repeat(len);
        (log_probs, means, stds)
    }

    /// Step 1: V(s_t) for every transition and V(s_T) for every env, with the current critic.
    pub fn evaluate_values(&self, batch: &RolloutBatch) -> (Vec<f32>, Vec<f32>) {
        let (ground_dim, space_dim) = batch.scan_dims;
        let mut values = vec![0.0; batch.len()];
        let mut bootstrap = vec![0.0; batch.num_envs];
        let piece = 2048;
        let networks = &self.networks;
        let normalizer = self.normalizer.as_ref();
        for (out, len, proprio, privileged, ground, space, command) in [
            (
                &mut values,
                batch.len(),
                &batch.proprio,
                &batch.privileged,
                &batch.ground_scan,
                &batch.space_scan,
                &batch.command,
            ),
            (
                &mut bootstrap,
                batch.num_envs,
                &batch.bootstrap.proprio,
                &batch.bootstrap.privileged,
                &batch.bootstrap.ground_scan,
                &batch.bootstrap.space_scan,
                &batch.bootstrap.command,
            ),
        ] {
            let pieces = len.div_ceil(piece);
            let results: Vec<Mutex<Vec<f32>>> =
                (0..pieces).map(|_| Mutex::new(Vec::new())).collect();
            self.run_chunks(pieces, |worker, p| {
                let start = p * piece;
                let n = piece.min(len - start);
                let mut normalized;
                let proprio_rows = &proprio[start * PROPRIO_DIM..][..n * PROPRIO_DIM];
                let proprio_input: &[f32] = match normalizer {
                    Some(normalizer) => {
                        normalized = proprio_rows.to_vec();
                        normalizer.normalize(&mut normalized);
                        &normalized
                    }
                    None => proprio_rows,
                };
                let mut piece_values = vec![0.0; n];
                critic_values(
                    networks,
                    n,
                    proprio_input,
                    &privileged[start * PRIVILEGED_DIM..][..n * PRIVILEGED_DIM],
                    &ground[start * ground_dim..][..n * ground_dim],
                    &space[start * space_dim..][..n * space_dim],
                    &command[start * COMMAND_DIM..][..n * COMMAND_DIM],
                    &mut worker.workspace,
                    &mut piece_values,
                );
                if let Ok(mut slot) = results[p].lock() {
                    *slot = piece_values;
                }
            });
            for (p, result) in results.into_iter().enumerate() {
                let piece_values = result
                    .into_inner()
                    .unwrap_or_else(|poisoned| poisoned.into_inner());
                out[p * piece..][..piece_values.len()].copy_from_slice(&piece_values);
            }
        }
        (values, bootstrap)
    }

    /// Step 2: GAE advantages and returns (advantages normalised over the batch when the
    /// config says so; returns use the raw advantages).
    pub fn compute_returns(
        &self,
        batch: &RolloutBatch,
        values: &[f32],
        bootstrap_values: &[f32],
    ) -> (Vec<f32>, Vec<f32>) {
        let mut advantages = vec![0.0; batch.len()];
        let mut returns = vec![0.0; batch.len()];
        compute_gae(
            batch.shape(),
            &batch.rewards,
            values,
            bootstrap_values,
            &batch.dones,
            &batch.timeouts,
            self.config.gamma,
            self.config.lambda,
            &mut advantages,
            &mut returns,
        );
        if self.config.normalize_advantages {
            normalize_in_place(&mut advantages);
        }
        (advantages, returns)
    }

    /// Steps 1–2 and π_old: the per-transition arrays the update trains on. With
    /// `ppo.symmetry_augmentation` it also returns the batch extended by its mirror image,
    /// whose mirrored half takes its originals' values, advantages, returns and log π_old
    /// (rsl_rl's `use_data_augmentation`, [`RolloutBatch::shared_with_mirror_image`]): the
    /// critic and GAE run on the collected half only, so the mirrored samples teach the
    /// original's outcome, and their ratio starts at π(M a | M s) / π_old(a | s), small where
    /// the policy is not yet symmetric. π_old's μ and σ, which the KL compares with, are the
    /// update-start policy's at each row's own state.
    ///
    /// # Errors
    /// A validation error of the mirrored batch.
    fn derive(
        &self,
        batch: &RolloutBatch,
    ) -> Result<(Option<RolloutBatch>, DerivedArrays), BatchError> {
        let (values, bootstrap_values) = self.evaluate_values(batch);
        let (advantages, returns) = self.compute_returns(batch, &values, &bootstrap_values);
        if !self.config.symmetry_augmentation {
            let (reference_log_probs, reference_means, reference_stds) =
                self.reference_policy(batch);
            let derived = DerivedArrays {
                acting_log_prob_gap: mean_absolute_gap(
                    &batch.action_log_probs,
                    &reference_log_probs,
                ),
                values,
                advantages,
                returns,
                reference_log_probs,
                reference_means,
                reference_stds,
            };
            return Ok((None, derived));
        }
        let augmented = batch.with_mirror_image(&self.mirror)?;
        let (augmented_log_probs, reference_means, reference_stds) =
            self.reference_policy(&augmented);
        let original_log_probs: Vec<f32> = augmented_log_probs
            .chunks_exact(augmented.num_envs.max(1))
            .flat_map(|step| &step[..batch.num_envs])
            .copied()
            .collect();
        let derived = DerivedArrays {
            acting_log_prob_gap: mean_absolute_gap(&batch.action_log_probs, &original_log_probs),
            values: batch.shared_with_mirror_image(&values),
            advantages: batch.shared_with_mirror_image(&advantages),
            returns: batch.shared_with_mirror_image(&returns),
            reference_log_probs: batch.shared_with_mirror_image(&original_log_probs),
            reference_means,
            reference_stds,
        };
        Ok((Some(augmented), derived))
    }

    /// Turns left–right canonicalization of the networks on or off (a resumed run's
    /// `network.mirror_canonicalization`): later updates train on canonicalized batches,
    /// and the policies published act canonicalized.
    pub fn set_mirror_canonicalization(&mut self, on: bool) {
        self.networks.set_mirror_canonicalization(on);
    }

    /// Whether the networks are canonicalized (`network.mirror_canonicalization`): their
    /// batches are then mirrored into the left half before the update
    /// ([`RolloutBatch::canonicalize_in_place`], [`Self::mirror`]).
    pub fn mirror_canonicalization(&self) -> bool {
        self.networks.layout().config().mirror_canonicalization
    }

    /// The Go2's mirror tables the trainer uses.
    pub fn mirror(&self) -> &Mirror {
        &self.mirror
    }

    /// One learning iteration on `batch` (steps 1–4 of the module docs). A minibatch whose
    /// gradient or KL is not finite is skipped and counted ([`UpdateStats::skipped_steps`]):
    /// Adam only ever steps on a finite, clipped gradient, so the parameters stay finite.
    ///
    /// # Errors
    /// [`TrainerError::Batch`] for a malformed batch (nothing is changed then).
    pub fn update(&mut self, batch: &RolloutBatch) -> Result<UpdateStats, TrainerError> {
        let started = Instant::now();
        batch.validate()?;
        // A canonicalized policy's networks see the left half only: train them on what they
        // saw when acting (the training loop canonicalizes its batch in place first).
        let canonical;
        let batch = if self.networks.layout().config().mirror_canonicalization
            && batch.has_right_half_rows()
        {
            canonical = batch.canonicalized(&self.mirror)?;
            &canonical
        } else {
            batch
        };
        let samples = if self.config.symmetry_augmentation {
            2 * batch.len()
        } else {
            batch.len()
        };
        let minibatches = self.config.minibatches;
        let minibatch_size = samples / minibatches;
        if minibatch_size == 0 {
            return Err(BatchError::TooSmall {
                samples,
                minibatches,
            }
            .into());
        }

        let (augmented, derived) = self.derive(batch)?;
        let derived_gap = derived.acting_log_prob_gap;
        let batch = augmented.as_ref().unwrap_or(batch);
        let DerivedArrays {
            values,
            advantages,
            returns,
            reference_log_probs,
            reference_means,
            reference_stds,
            acting_log_prob_gap: _,
        } = &derived;
        let derived = Derived {
            reference_log_probs,
            advantages,
            returns,
            values,
            reference_means,
            reference_stds,
        };
        let settings = LossSettings::from_config(&self.config);
        let chunks =
            (self.compute.threads * self.compute.chunks_per_thread).clamp(1, minibatch_size);
        let chunk_size = minibatch_size.div_ceil(chunks);

        let mut sums = LossTerms::default();
        let (mut kl_sum, mut grad_norm_sum, mut steps, mut skipped) = (0.0, 0.0, 0usize, 0usize);
        let mut order: Vec<usize> = (0..batch.len()).collect();
        for _epoch in 0..self.config.epochs {
            order.shuffle(&mut self.rng);
            for minibatch in order.chunks_exact(minibatch_size).take(minibatches) {
                let terms =
                    self.minibatch_gradient(batch, &derived, minibatch, chunk_size, &settings);
                if !self.config.collision_estimator {
                    // ĉ's parameters are frozen (PyTorch's `requires_grad = False`).
                    for range in self.networks.layout().collision_estimate_ranges() {
                        self.gradient[range].fill(0.0);
                    }
                }
                let grad_norm = clip_gradient_norm(&mut self.gradient, self.config.max_grad_norm);
                let kl = terms.kl_sum / minibatch_size as f64;
                if !(grad_norm.is_finite() && kl.is_finite()) {
                    skipped += 1;
                    continue;
                }
                // Adaptive KL schedule on this minibatch's KL, before the step (rsl_rl).
                self.learning_rate = adapt_learning_rate(self.learning_rate, kl, &self.config);
                self.adam.step(
                    self.learning_rate,
                    self.networks.parameters_mut(),
                    &self.gradient,
                    &mut self.adam_state,
                );
                sums += terms;
                kl_sum += kl;
                grad_norm_sum += f64::from(grad_norm);
                steps += 1;
            }
        }

        if let Some(normalizer) = &mut self.normalizer {
            normalizer.update(&batch.proprio);
        }
        self.iteration += 1;
        let per_step = 1.0 / steps.max(1) as f64;
        let log_std = self.networks.log_std();
        Ok(UpdateStats {
            iteration: self.iteration,
            samples: batch.len(),
            policy_loss: sums.surrogate * per_step,
            value_loss: sums.value * per_step,
            entropy: sums.entropy * per_step,
            approx_kl: kl_sum * per_step,
            clip_fraction: sums.clipped_count / sums.samples.max(1.0),
            explained_variance: explained_variance(values, returns),
            learning_rate: self.learning_rate,
            collision_bce: sums.collision_bce * per_step,
            velocity_mse: sums.velocity_mse * per_step,
            latent_mse: sums.latent_mse * per_step,
            reconstruction_mse: sums.reconstruction_mse * per_step,
            mirror_loss: sums.mirror * per_step,
            total_loss: sums.total * per_step,
            grad_norm: grad_norm_sum * per_step,
            skipped_steps: skipped,
            latent_norm: sums.latent_norm_sum / sums.samples.max(1.0),
            latent_norm_ratio: sums.latent_norm_ratio_sum / sums.samples.max(1.0),
            latent_cosine: sums.latent_cosine_sum / sums.samples.max(1.0),
            mean_return: mean(returns),
            mean_value: mean(values),
            action_std: log_std.iter().map(|s| f64::from(s.exp())).sum::<f64>()
                / log_std.len() as f64,
            acting_log_prob_gap: derived_gap,
            update_s: started.elapsed().as_secs_f64(),
        })
    }

    /// Gradient of one minibatch into `self.gradient`; returns its loss terms.
    fn minibatch_gradient(
        &mut self,
        batch: &RolloutBatch,
        derived: &Derived<'_>,
        indices: &[usize],
        chunk_size: usize,
        settings: &LossSettings,
    ) -> LossTerms {
        let networks = &self.networks;
        let normalizer = self.normalizer.as_ref();
        let minibatch_size = indices.len();
        let chunks = indices
            .len()
            .div_ceil(chunk_size)
            .min(self.chunk_outputs.len());
        let chunk_size = indices.len().div_ceil(chunks);
        let outputs = &self.chunk_outputs;
        let mirror_coef = f64::from(self.config.mirror_loss_coef);
        let mirror = (mirror_coef > 0.0).then_some(&self.mirror);
        let mirror_samples = self.config.mirror_loss_samples;
        // The mirror loss is the mean over the samples it mirrors.
        let mirrored_in_minibatch = if mirror.is_some() {
            indices
                .iter()
                .filter(|&&index| {
                    mirror_samples.selects(&batch.command[index * COMMAND_DIM..][..COMMAND_DIM])
                })
                .count()
        } else {
            0
        };
        self.run_chunks(chunks, |worker, chunk| {
            let rows = &indices[chunk * chunk_size..((chunk + 1) * chunk_size).min(indices.len())];
            worker.gather(batch, derived, rows, normalizer, mirror);
            let ChunkWorker {
                gathered,
                mirrored,
                workspace,
            } = &mut *worker;
            let inputs = MinibatchInputs::from_fields(gathered, rows.len());
            let mut output = lock(&outputs[chunk]);
            let ChunkOutput { gradient, terms } = &mut *output;
            gradient.fill(0.0);
            *terms = loss_and_gradient(
                networks,
                &inputs,
                settings,
                minibatch_size,
                workspace,
                gradient,
            );
            if let Some(mirror) = mirror.filter(|_| mirrored_in_minibatch > 0) {
                let [history, proprio, command, target_means] = mirrored;
                let means = workspace.action_means(rows.len());
                target_means.resize(means.len(), 0.0);
                mirror.actions.apply_rows(means, target_means);
                // Keep the selected rows, in order, at the front of each mirrored field.
                let mut kept = 0;
                for row in 0..rows.len() {
                    let unmirrored_command = &gathered[2][row * COMMAND_DIM..][..COMMAND_DIM];
                    if !mirror_samples.selects(unmirrored_command) {
                        continue;
                    }
                    if kept != row {
                        for (field, width) in [
                            (&mut *history, HISTORY_DIM),
                            (&mut *proprio, PROPRIO_DIM),
                            (&mut *command, COMMAND_DIM),
                            (&mut *target_means, NUM_JOINTS),
                        ] {
                            field.copy_within(row * width..(row + 1) * width, kept * width);
                        }
                    }
                    kept += 1;
                }
                if kept > 0 {
                    let mirror_inputs = MirrorInputs {
                        len: kept,
                        history: &history[..kept * HISTORY_DIM],
                        proprio: &proprio[..kept * PROPRIO_DIM],
                        command: &command[..kept * COMMAND_DIM],
                        target_means: &target_means[..kept * NUM_JOINTS],
                    };
                    terms.mirror = mirror_loss_and_gradient(
                        networks,
                        &mirror_inputs,
                        mirror_coef,
                        mirrored_in_minibatch,
                        workspace,
                        gradient,
                    );
                    terms.total += mirror_coef * terms.mirror;
                }
            }
        });
        // Sum in chunk order (deterministic), in parallel over parameter ranges.
        let outputs: Vec<_> = self.chunk_outputs[..chunks].iter().map(lock).collect();
        let mut terms = LossTerms::default();
        for output in &outputs {
            terms += output.terms;
        }
        let span = 1 << 16;
        self.pool.install(|| {
            self.gradient
                .par_chunks_mut(span)
                .enumerate()
                .for_each(|(block, total)| {
                    let range = block * span..block * span + total.len();
                    total.copy_from_slice(&outputs[0].gradient[range.clone()]);
                    for output in &outputs[1..] {
                        for (t, &g) in total.iter_mut().zip(&output.gradient[range.clone()]) {
                            *t += g;
                        }
                    }
                });
        });
        terms
    }
}

/// The networks [`PplTrainer::warm_started_acting`] takes: the estimator and the actor act,
/// and the decoder trains the estimator.
const ACTING_NETWORKS: [Network; 3] = [Network::Estimator, Network::Decoder, Network::Actor];

/// The warm starts' refusal, naming both sides' hidden widths and encoder inputs.
fn network_mismatch(theirs: &PplLayout, ours: &PplLayout) -> TrainerError {
    let describe = |layout: &PplLayout| {
        format!(
            "{:?}, encoders of {:?}",
            layout.config(),
            layout.scan_dims()
        )
    };
    TrainerError::NetworkMismatch {
        theirs: describe(theirs),
        ours: describe(ours),
    }
}

/// Locks a mutex, taking the data even if a panicking thread poisoned it.
fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Mean |a − b| over two equally long arrays (0 for none).
fn mean_absolute_gap(a: &[f32], b: &[f32]) -> f64 {
    let sum: f64 = a.iter().zip(b).map(|(x, y)| f64::from((x - y).abs())).sum();
    sum / a.len().max(1) as f64
}

fn mean(values: &[f32]) -> f64 {
    values.iter().map(|&v| f64::from(v)).sum::<f64>() / values.len().max(1) as f64
}

/// 1 − Var(R − V) / Var(R) (NaN-free: 0 when Var(R) = 0).
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let variance = |xs: &mut dyn Iterator<Item = f64>| {
        let xs: Vec<f64> = xs.collect();
        let m = xs.iter().sum::<f64>() / xs.len().max(1) as f64;
        xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len().max(1) as f64
    };
    let var_returns = variance(&mut returns.iter().map(|&r| f64::from(r)));
    if var_returns == 0.0 {
        return 0.0;
    }
    let var_residual = variance(&mut returns.iter().zip(values).map(|(&r, &v)| f64::from(r - v)));
    1.0 - var_residual / var_returns
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::MirrorLossSamples;
    use common::layout::{
        ESTIMATE_COLLISION_LOGITS, ESTIMATE_VELOCITY, HISTORY_LEN, PRIVILEGED_BASE_LIN_VEL,
        SCAN_HALF_DIM,
    };
    use common::nn::{
        sample_gaussian_actions, PolicyWorkspace, TensorFile, ABSENT_COLLISION_LOGIT,
    };
    use rand::Rng;

    /// A point mass on a plane whose velocity is set by the first two action dimensions,
    /// v = clip(a, ±1) m/s, p ← p + v·dt, dt = 0.1 s; reward −0.1·‖p‖² per step; episodes of
    /// 50 steps end by time-out, or by termination (reward −1) when ‖p‖ > 3 m. The other ten
    /// action dimensions do nothing. o_p holds p and v; the privileged velocity is v.
    struct PointMass {
        position: Vec<[f32; 2]>,
        velocity: Vec<[f32; 2]>,
        steps: Vec<usize>,
        history: Vec<f32>,
    }

    const EPISODE_STEPS: usize = 50;
    const DT: f32 = 0.1;

    impl PointMass {
        fn new(num_envs: usize, rng: &mut ChaCha8Rng) -> Self {
            let mut env = Self {
                position: vec![[0.0; 2]; num_envs],
                velocity: vec![[0.0; 2]; num_envs],
                steps: vec![0; num_envs],
                history: vec![0.0; num_envs * HISTORY_DIM],
            };
            for i in 0..num_envs {
                env.reset(i, rng);
                env.steps[i] = rng.random_range(0..EPISODE_STEPS);
            }
            env
        }

        fn reset(&mut self, i: usize, rng: &mut ChaCha8Rng) {
            self.position[i] = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            self.velocity[i] = [0.0; 2];
            self.steps[i] = 0;
            let frame = self.frame(i);
            for k in 0..HISTORY_LEN {
                self.history[i * HISTORY_DIM + k * PROPRIO_DIM..][..PROPRIO_DIM]
                    .copy_from_slice(&frame);
            }
        }

        fn frame(&self, i: usize) -> [f32; PROPRIO_DIM] {
            let mut frame = [0.0; PROPRIO_DIM];
            frame[..2].copy_from_slice(&self.position[i]);
            frame[2..4].copy_from_slice(&self.velocity[i]);
            frame
        }

        fn push_frame(&mut self, i: usize) {
            let frame = self.frame(i);
            let history = &mut self.history[i * HISTORY_DIM..][..HISTORY_DIM];
            history.copy_within(PROPRIO_DIM.., 0);
            history[HISTORY_DIM - PROPRIO_DIM..].copy_from_slice(&frame);
        }

        fn write_critic_observation(
            &self,
            i: usize,
            proprio: &mut [f32],
            privileged: &mut [f32],
            scans: [&mut [f32]; 2],
        ) {
            proprio.copy_from_slice(&self.frame(i));
            privileged.fill(0.0);
            privileged[PRIVILEGED_BASE_LIN_VEL.start] = self.velocity[i][0];
            privileged[PRIVILEGED_BASE_LIN_VEL.start + 1] = self.velocity[i][1];
            for scan in scans {
                scan.fill(1.0);
            }
        }

        /// Applies one action; returns (reward, terminated, timed out).
        #[allow(clippy::needless_range_loop)]
        fn step(&mut self, i: usize, action: &[f32]) -> (f32, bool, bool) {
            for axis in 0..2 {
                self.velocity[i][axis] = action[axis].clamp(-1.0, 1.0);
                self.position[i][axis] += self.velocity[i][axis] * DT;
            }
            self.steps[i] += 1;
            let [x, y] = self.position[i];
            let distance_sq = x * x + y * y;
            if distance_sq > 9.0 {
                return (-1.0, true, false);
            }
            (-0.1 * distance_sq, false, self.steps[i] >= EPISODE_STEPS)
        }
    }

    fn collect(
        env: &mut PointMass,
        policy: &PolicyNetworks,
        num_steps: usize,
        rng: &mut ChaCha8Rng,
    ) -> RolloutBatch {
        let n = env.position.len();
        let mut batch = RolloutBatch::zeros(n, num_steps);
        let mut workspace = PolicyWorkspace::new(policy, n);
        let command = vec![0.0; n * COMMAND_DIM];
        for step in 0..num_steps {
            let base = step * n;
            let mut proprio = vec![0.0; n * PROPRIO_DIM];
            for i in 0..n {
                let row = base + i;
                batch.history[row * HISTORY_DIM..][..HISTORY_DIM]
                    .copy_from_slice(&env.history[i * HISTORY_DIM..][..HISTORY_DIM]);
                let (ground, space) = (
                    &mut batch.ground_scan[row * SCAN_HALF_DIM..][..SCAN_HALF_DIM],
                    &mut batch.space_scan[row * SCAN_HALF_DIM..][..SCAN_HALF_DIM],
                );
                env.write_critic_observation(
                    i,
                    &mut batch.proprio[row * PROPRIO_DIM..][..PROPRIO_DIM],
                    &mut batch.privileged[row * PRIVILEGED_DIM..][..PRIVILEGED_DIM],
                    [ground, space],
                );
                proprio[i * PROPRIO_DIM..][..PROPRIO_DIM]
                    .copy_from_slice(&batch.proprio[row * PROPRIO_DIM..][..PROPRIO_DIM]);
            }
            let history = batch.history[base * HISTORY_DIM..][..n * HISTORY_DIM].to_vec();
            let output = policy.forward(&history, &proprio, &command, n, &mut workspace);
            let means = output.action_mean.to_vec();
            let mut actions = vec![0.0; n * NUM_JOINTS];
            let mut log_probs = vec![0.0; n];
            sample_gaussian_actions(&means, policy.log_std(), rng, &mut actions, &mut log_probs);
            let stds: Vec<f32> = policy.log_std().iter().map(|s| s.exp()).collect();
            for i in 0..n {
                let row = base + i;
                let action = &actions[i * NUM_JOINTS..][..NUM_JOINTS];
                batch.actions[row * NUM_JOINTS..][..NUM_JOINTS].copy_from_slice(action);
                batch.action_means[row * NUM_JOINTS..][..NUM_JOINTS]
                    .copy_from_slice(&means[i * NUM_JOINTS..][..NUM_JOINTS]);
                batch.action_stds[row * NUM_JOINTS..][..NUM_JOINTS].copy_from_slice(&stds);
                batch.action_log_probs[row] = log_probs[i];
                let (reward, terminated, timed_out) = env.step(i, action);
                batch.rewards[row] = reward;
                batch.dones[row] = terminated || timed_out;
                batch.timeouts[row] = timed_out;
                batch.next_proprio[row * PROPRIO_DIM..][..PROPRIO_DIM]
                    .copy_from_slice(&env.frame(i));
                if terminated || timed_out {
                    env.reset(i, rng);
                } else {
                    env.push_frame(i);
                }
            }
        }
        for i in 0..n {
            let b = &mut batch.bootstrap;
            env.write_critic_observation(
                i,
                &mut b.proprio[i * PROPRIO_DIM..][..PROPRIO_DIM],
                &mut b.privileged[i * PRIVILEGED_DIM..][..PRIVILEGED_DIM],
                [
                    &mut b.ground_scan[i * SCAN_HALF_DIM..][..SCAN_HALF_DIM],
                    &mut b.space_scan[i * SCAN_HALF_DIM..][..SCAN_HALF_DIM],
                ],
            );
        }
        batch
    }

    /// Mean return of the deterministic policy (μ) over fixed starts, whole episodes.
    fn evaluate(policy: &PolicyNetworks) -> f64 {
        let mut rng = ChaCha8Rng::seed_from_u64(999);
        let n = 32;
        let mut env = PointMass::new(n, &mut rng);
        for i in 0..n {
            env.reset(i, &mut rng);
        }
        let mut workspace = PolicyWorkspace::new(policy, 1);
        let mut total = 0.0;
        for i in 0..n {
            for _ in 0..EPISODE_STEPS {
                let frame = env.frame(i);
                let (action, _) = policy.act_deterministic(
                    &env.history[i * HISTORY_DIM..][..HISTORY_DIM],
                    &frame,
                    &[0.0; 3],
                    &mut workspace,
                );
                let (reward, terminated, _) = env.step(i, &action);
                total += f64::from(reward);
                if terminated {
                    break;
                }
                env.push_frame(i);
            }
        }
        total / n as f64
    }

    fn small_networks() -> NetworkConfig {
        NetworkConfig {
            proprio_encoder_hidden: vec![32],
            proprio_decoder_hidden: vec![16],
            ground_encoder_hidden: vec![8],
            space_encoder_hidden: vec![8],
            feature_encoder_hidden: vec![8],
            actor_hidden: vec![64, 64],
            critic_hidden: vec![64, 64],
            ..NetworkConfig::default()
        }
    }

    /// Trains on the point mass for 40 iterations and checks that it learnt to steer.
    fn learn_point_mass(config: &PpoConfig) {
        let mut trainer = PplTrainer::new(&small_networks(), config, 7).expect("trainer");
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut env = PointMass::new(64, &mut rng);
        let untrained = evaluate(&trainer.to_policy_networks());
        let mut last = UpdateStats::default();
        for _ in 0..40 {
            let batch = collect(
                &mut env,
                &trainer.to_policy_networks(),
                config.steps_per_env,
                &mut rng,
            );
            last = trainer.update(&batch).expect("update");
            assert!(last.total_loss.is_finite());
        }
        let trained = evaluate(&trainer.to_policy_networks());
        // Standing still from these starts returns about −3.3; a policy that steers onto
        // the target within about a second returns better than −1.0.
        eprintln!("untrained {untrained:.3}, trained {trained:.3}, stats {last:?}");
        assert!(
            trained > -1.0,
            "trained return {trained:.3} (untrained {untrained:.3})"
        );
        assert!(last.value_loss < 0.05, "value loss {:.3}", last.value_loss);
        assert!(
            last.velocity_mse < 0.05,
            "velocity estimate MSE {:.3}",
            last.velocity_mse
        );
    }

    #[test]
    fn ppo_learns_to_drive_a_point_mass_to_the_target() {
        // f32 GEMMs, whatever the default (the bf16 test below takes the other path).
        learn_point_mass(&PpoConfig {
            precision: Precision::F32,
            ..PpoConfig::default()
        });
    }

    /// `ppo.precision = "bf16"`: bf16 GEMMs where this CPU has them, the f32 fallback where it
    /// has not (both must learn).
    #[test]
    fn ppo_learns_the_point_mass_with_bf16_gemms() {
        let kernel = if common::nn::matrix::bf16_native() {
            "AVX512-BF16"
        } else {
            "the f32 fallback (no bf16 instructions here)"
        };
        eprintln!("bf16 update on {kernel}");
        learn_point_mass(&PpoConfig {
            precision: Precision::Bf16,
            ..PpoConfig::default()
        });
    }

    #[test]
    fn checkpoints_resume_bit_exactly() {
        let mut config = PpoConfig {
            observation_normalizer: true,
            ..PpoConfig::default()
        };
        config.minibatches = 2;
        config.epochs = 2;
        let mut trainer = PplTrainer::new(&small_networks(), &config, 3).expect("trainer");
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut env = PointMass::new(8, &mut rng);
        let batch = collect(&mut env, &trainer.to_policy_networks(), 6, &mut rng);
        trainer.update(&batch).expect("first update");
        let bytes = trainer.checkpoint_bytes().expect("checkpoint");
        let mut resumed = PplTrainer::from_checkpoint(&bytes, &config, ComputeOptions::default())
            .expect("resume");
        assert_eq!(resumed.iteration(), 1);
        assert_eq!(resumed.learning_rate(), trainer.learning_rate());
        assert_eq!(resumed.normalizer(), trainer.normalizer());
        let batch = collect(&mut env, &trainer.to_policy_networks(), 6, &mut rng);
        let a = trainer.update(&batch).expect("original");
        let b = resumed.update(&batch).expect("resumed");
        assert_eq!(
            trainer.networks(),
            resumed.networks(),
            "parameters diverged after resume"
        );
        assert_eq!(trainer.adam_state, resumed.adam_state);
        assert_eq!(
            (a.policy_loss, a.value_loss, a.approx_kl),
            (b.policy_loss, b.value_loss, b.approx_kl)
        );
        // (The bytes themselves may differ: safetensors writes metadata in hash-map order.)
        let decode = |t: &PplTrainer| {
            TensorFile::from_bytes(&t.checkpoint_bytes().expect("bytes")).expect("decode")
        };
        assert_eq!(decode(&trainer), decode(&resumed));
        let mut damaged = bytes.clone();
        damaged.truncate(bytes.len() / 2);
        assert!(matches!(
            PplTrainer::from_checkpoint(&damaged, &config, ComputeOptions::default()),
            Err(TrainerError::Weights(_))
        ));
    }

    /// w/o CE and the baseline: ĉ is out of the policy from the start (also when warm
    /// started from a run that learned it), weights zero and biases at the absent logit,
    /// and stays so through updates while the rest of the estimator trains; with the
    /// estimator on, the same update moves those parameters.
    #[test]
    fn without_the_collision_estimator_its_outputs_stay_absent_and_the_rest_trains() {
        let with = PpoConfig::default();
        let without = PpoConfig {
            collision_estimator: false,
            ..PpoConfig::default()
        };
        let collision_parameters = |trainer: &PplTrainer| -> [Vec<f32>; 2] {
            trainer
                .networks()
                .layout()
                .collision_estimate_ranges()
                .map(|range| trainer.networks().parameters()[range].to_vec())
        };
        let removed = |trainer: &PplTrainer| {
            let [weight, bias] = collision_parameters(trainer);
            weight.iter().all(|w| *w == 0.0) && bias.iter().all(|b| *b == ABSENT_COLLISION_LOGIT)
        };
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut env = PointMass::new(8, &mut rng);
        let mut source = PplTrainer::new(&small_networks(), &with, 3).expect("trainer");
        let batch = collect(&mut env, &source.to_policy_networks(), 6, &mut rng);
        let before = collision_parameters(&source);
        assert!(!removed(&source));
        source.update(&batch).expect("update");
        assert_ne!(collision_parameters(&source), before, "L_c trains ĉ");

        let layout = PplLayout::new(&small_networks());
        let mut trainer =
            PplTrainer::warm_started(&layout, &without, 9, &source).expect("warm start");
        assert!(removed(&trainer));
        let estimator_before = trainer.networks().network(Network::Estimator).to_vec();
        for _ in 0..2 {
            trainer.update(&batch).expect("update");
        }
        assert!(removed(&trainer));
        assert_ne!(
            trainer.networks().network(Network::Estimator),
            &estimator_before[..],
            "v̂ and ẑ still train"
        );
        let policy = trainer.to_policy_networks();
        let mut workspace = PolicyWorkspace::new(&policy, 1);
        let output = policy.forward(
            &vec![0.3; HISTORY_DIM],
            &[0.3; PROPRIO_DIM],
            &[0.5, 0.0, 0.0],
            1,
            &mut workspace,
        );
        let estimate = output.estimate;
        assert!(estimate[ESTIMATE_COLLISION_LOGITS]
            .iter()
            .all(|c| *c == ABSENT_COLLISION_LOGIT));
        assert!(estimate[ESTIMATE_VELOCITY].iter().any(|v| *v != 0.0));

        let fresh = PplTrainer::new(&small_networks(), &without, 3).expect("trainer");
        assert!(removed(&fresh));
        assert!(fresh.parameters_are_finite());
    }

    #[test]
    fn a_warm_start_takes_the_networks_and_starts_training_anew() {
        let config = PpoConfig {
            observation_normalizer: true,
            ..PpoConfig::default()
        };
        let mut source = PplTrainer::new(&small_networks(), &config, 3).expect("trainer");
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut env = PointMass::new(8, &mut rng);
        let batch = collect(&mut env, &source.to_policy_networks(), 6, &mut rng);
        source.update(&batch).expect("update");
        let layout = PplLayout::new(&small_networks());
        let warm = PplTrainer::warm_started(&layout, &config, 9, &source).expect("warm start");
        assert_eq!(warm.networks(), source.networks());
        assert_eq!(warm.normalizer(), source.normalizer());
        assert_eq!(warm.iteration(), 0);
        assert_eq!(warm.learning_rate(), f64::from(config.learning_rate));
        assert!(warm.adam_state.first_moment.iter().all(|m| *m == 0.0));
        let other = NetworkConfig {
            actor_hidden: vec![8],
            ..small_networks()
        };
        assert!(matches!(
            PplTrainer::warm_started(&PplLayout::new(&other), &config, 9, &source),
            Err(TrainerError::NetworkMismatch { .. })
        ));
        // The same widths with another view's encoders (the elevation map's) do not fit either.
        let elevation = PplLayout::with_scan_dims(&small_networks(), (187, 0));
        assert!(matches!(
            PplTrainer::warm_started(&elevation, &config, 9, &source),
            Err(TrainerError::NetworkMismatch { .. })
        ));

        // Taking the acting networks only: they are the source's, under any view; the
        // encoders and the critic are new, and other hidden widths are still refused.
        let acting = PplTrainer::warm_started_acting(&elevation, &config, 9, &source)
            .expect("acting networks of a polar run into an elevation-map run");
        for network in [Network::Estimator, Network::Decoder, Network::Actor] {
            assert_eq!(
                acting.networks().network(network),
                source.networks().network(network),
                "{network:?}"
            );
        }
        assert_eq!(acting.networks().log_std(), source.networks().log_std());
        assert_eq!(acting.normalizer(), source.normalizer());
        assert_eq!(acting.networks().layout().scan_dims(), (187, 0));
        assert_ne!(
            acting.networks().network(Network::Critic),
            source.networks().network(Network::Critic)
        );
        assert!(matches!(
            PplTrainer::warm_started_acting(&PplLayout::new(&other), &config, 9, &source),
            Err(TrainerError::NetworkMismatch { .. })
        ));
        // Into w/o MLP: PointNet scan encoders over Cartesian points, the acting networks
        // the source's.
        let point_net = PplLayout::with_scan_dims(
            &NetworkConfig {
                terrain_encoder: common::config::TerrainEncoder::PointNet,
                ..small_networks()
            },
            (2160, 2160),
        );
        let acting = PplTrainer::warm_started_acting(&point_net, &config, 9, &source)
            .expect("acting networks of a polar run into a PointNet run");
        assert_eq!(
            acting.networks().network(Network::Actor),
            source.networks().network(Network::Actor)
        );
        assert!(matches!(
            acting.networks().layout().encoder(Network::GroundEncoder),
            common::nn::EncoderShape::PointNet(_)
        ));
    }

    #[test]
    fn the_mirror_loss_makes_the_policy_act_as_its_own_mirror_image() {
        let batch = crate::bench::synthetic_batch(4, 6, 2);
        // The mirror MSE after 20 updates, trained with weight `coef` (1e-9: measured only).
        let mirror_mse_after_training = |coef: f32| {
            let config = PpoConfig {
                mirror_loss_coef: coef,
                ..PpoConfig::default()
            };
            let mut trainer = PplTrainer::new(&small_networks(), &config, 5).expect("trainer");
            let mut last = 0.0;
            for _ in 0..20 {
                last = trainer.update(&batch).expect("update").mirror_loss;
            }
            last
        };
        let without = mirror_mse_after_training(1e-9);
        let with = mirror_mse_after_training(10.0);
        assert!(without > 0.0, "an untrained policy is not symmetric");
        assert!(
            with < 0.5 * without,
            "mirror MSE {with} with the loss against {without} without"
        );
        // Off by default: nothing is computed or reported.
        let mut plain =
            PplTrainer::new(&small_networks(), &PpoConfig::default(), 5).expect("trainer");
        assert_eq!(plain.update(&batch).expect("update").mirror_loss, 0.0);
    }

    /// `mirror_loss_samples = "left_side_first"` mirrors only the samples commanded left side
    /// first: the reported loss is the MSE over exactly those, and a batch without any
    /// trains as if the loss were off.
    #[test]
    fn the_left_side_first_mirror_loss_mirrors_only_left_side_first_samples() {
        let one_pass = PpoConfig {
            epochs: 1,
            minibatches: 1,
            mirror_loss_coef: 1.0,
            mirror_loss_samples: MirrorLossSamples::LeftSideFirst,
            precision: Precision::F32,
            ..PpoConfig::default()
        };
        let batch = crate::bench::synthetic_batch(4, 6, 2);
        let n = batch.len();
        let mut trainer = PplTrainer::new(&small_networks(), &one_pass, 5).expect("trainer");
        // The MSE of the policy before the update, by hand, over the selected rows.
        let policy = trainer.to_policy_networks();
        let mirror = Mirror::go2();
        let mut workspace = PolicyWorkspace::new(&policy, n);
        let means = policy
            .forward(
                &batch.history,
                &batch.proprio,
                &batch.command,
                n,
                &mut workspace,
            )
            .action_mean
            .to_vec();
        let mirrored = |permutation: &common::symmetry::SignedPermutation, rows: &[f32]| {
            let mut out = vec![0.0; rows.len()];
            permutation.apply_rows(rows, &mut out);
            out
        };
        let (history, proprio, command) = (
            mirrored(&mirror.history, &batch.history),
            mirrored(&mirror.proprio, &batch.proprio),
            mirrored(&mirror.command, &batch.command),
        );
        let mirrored_means = policy
            .forward(&history, &proprio, &command, n, &mut workspace)
            .action_mean
            .to_vec();
        let target = mirrored(&mirror.actions, &means);
        let row_mse = |row: usize| {
            (0..NUM_JOINTS)
                .map(|j| {
                    let d = f64::from(mirrored_means[row * NUM_JOINTS + j])
                        - f64::from(target[row * NUM_JOINTS + j]);
                    d * d
                })
                .sum::<f64>()
                / NUM_JOINTS as f64
        };
        let selected: Vec<usize> = (0..n)
            .filter(|&row| {
                MirrorLossSamples::LeftSideFirst
                    .selects(&batch.command[row * COMMAND_DIM..][..COMMAND_DIM])
            })
            .collect();
        assert!(
            !selected.is_empty() && selected.len() < n / 2,
            "{}",
            selected.len()
        );
        let expected =
            selected.iter().map(|&row| row_mse(row)).sum::<f64>() / selected.len() as f64;
        let everyone = (0..n).map(row_mse).sum::<f64>() / n as f64;
        let reported = trainer.update(&batch).expect("update").mirror_loss;
        assert!(
            (reported - expected).abs() < 1e-4 * expected,
            "reported {reported}, by hand {expected} (all rows: {everyone})"
        );
        assert!((everyone - expected).abs() > 1e-3 * expected);

        // No left-side-first sample: the same update as with the loss off.
        let mut rightward = batch.clone();
        for command in rightward.command.chunks_exact_mut(COMMAND_DIM) {
            command[1] = -command[1].abs();
        }
        let mut with = PplTrainer::new(&small_networks(), &one_pass, 5).expect("trainer");
        let off = PpoConfig {
            mirror_loss_coef: 0.0,
            ..one_pass.clone()
        };
        let mut without = PplTrainer::new(&small_networks(), &off, 5).expect("trainer");
        assert_eq!(with.update(&rightward).expect("update").mirror_loss, 0.0);
        without.update(&rightward).expect("update");
        assert_eq!(
            with.networks().parameters(),
            without.networks().parameters()
        );
    }

    #[test]
    fn symmetry_augmentation_gives_the_mirror_image_its_originals_advantages_and_log_probs() {
        let plain_config = PpoConfig {
            minibatches: 2,
            epochs: 2,
            ..PpoConfig::default()
        };
        let augmented_config = PpoConfig {
            symmetry_augmentation: true,
            ..plain_config.clone()
        };
        let batch = crate::bench::synthetic_batch(4, 6, 2);
        let by_hand = batch.with_mirror_image(&Mirror::go2()).expect("valid");
        let augmented = PplTrainer::new(&small_networks(), &augmented_config, 5).expect("trainer");
        let plain = PplTrainer::new(&small_networks(), &plain_config, 5).expect("trainer");

        let (extended, derived) = augmented.derive(&batch).expect("valid batch");
        assert_eq!(extended.as_ref(), Some(&by_hand));
        let (_, original) = plain.derive(&batch).expect("valid batch");
        let (_, of_the_image) = plain.derive(&by_hand).expect("valid batch");
        let (envs, augmented_envs) = (batch.num_envs, by_hand.num_envs);
        for step in 0..batch.num_steps {
            for env in 0..envs {
                let from = step * envs + env;
                for row in [
                    step * augmented_envs + env,
                    step * augmented_envs + envs + env,
                ] {
                    assert_eq!(derived.advantages[row], original.advantages[from]);
                    assert_eq!(derived.returns[row], original.returns[from]);
                    assert_eq!(derived.values[row], original.values[from]);
                    assert_eq!(
                        derived.reference_log_probs[row],
                        original.reference_log_probs[from]
                    );
                }
            }
        }
        // μ_old for the KL is the policy's at each row's own state, the image's included.
        assert_eq!(derived.reference_means, of_the_image.reference_means);
        // Which is not the image treated as collected data of its own: that has other
        // advantages (its own values) and log π_old (the policy's density of M a at M s).
        let image_row = envs; // step 0, env 0's mirror image
        assert_ne!(
            derived.reference_log_probs[image_row],
            of_the_image.reference_log_probs[image_row]
        );
        assert_ne!(
            derived.advantages[image_row],
            of_the_image.advantages[image_row]
        );

        let mut augmented = augmented;
        let stats = augmented.update(&batch).expect("augmented update");
        assert_eq!(stats.samples, 2 * batch.len());
        assert!(stats.total_loss.is_finite());
    }

    #[test]
    fn a_canonicalized_trainer_learns_on_the_left_half_image_of_what_its_policy_acted() {
        let config = PpoConfig {
            minibatches: 2,
            epochs: 2,
            // A narrow Gaussian, so that acting with another mean shows in the densities.
            initial_action_std: 0.1,
            ..PpoConfig::default()
        };
        let canonical_networks = NetworkConfig {
            mirror_canonicalization: true,
            ..small_networks()
        };
        let mut canonical = PplTrainer::new(&canonical_networks, &config, 5).expect("trainer");
        let mut plain = PplTrainer::new(&small_networks(), &config, 5).expect("trainer");
        // The policy it publishes acts canonicalized.
        let policy = canonical.to_policy_networks();
        assert!(policy.config().mirror_canonicalization);
        // A batch acted by that policy, as a worker acts (both halves of commands).
        let mut batch = crate::bench::synthetic_batch(4, 6, 2);
        let len = batch.len();
        let mut workspace = PolicyWorkspace::new(&policy, len);
        let means = policy
            .forward(
                &batch.history,
                &batch.proprio,
                &batch.command,
                len,
                &mut workspace,
            )
            .action_mean
            .to_vec();
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        policy.sample_actions(
            &means,
            &batch.command,
            &mut rng,
            &mut batch.actions,
            &mut batch.action_log_probs,
        );
        batch.action_means = means;
        let image = batch.canonicalized(&Mirror::go2()).expect("polar batch");
        assert_ne!(image, batch, "some rows are in the right half");
        // π_old at update start is the acting policy: the same densities, row by row.
        let (reference, _, _) = canonical.reference_policy(&image);
        for (row, (got, acted)) in reference.iter().zip(&batch.action_log_probs).enumerate() {
            assert!((got - acted).abs() < 1e-3, "row {row}: {got} vs {acted}");
        }
        // A learner that did not canonicalize would start its ratio from other densities:
        // the gap metric shows it.
        let unaware = PplTrainer::new(&small_networks(), &config, 5).expect("trainer");
        let (_, unaware_derived) = unaware.derive(&batch).expect("valid batch");
        assert!(
            unaware_derived.acting_log_prob_gap > 0.1,
            "{}",
            unaware_derived.acting_log_prob_gap
        );
        // The update trains the networks on the canonicalized batch, nothing else.
        let a = canonical.update(&batch).expect("canonicalized update");
        assert!(a.acting_log_prob_gap < 1e-3, "{}", a.acting_log_prob_gap);
        let b = plain.update(&image).expect("plain update on the image");
        assert_eq!(a.total_loss, b.total_loss);
        assert_eq!(
            canonical.networks().parameters(),
            plain.networks().parameters()
        );
    }

    #[test]
    fn a_malformed_batch_changes_nothing() {
        let config = PpoConfig::default();
        let mut trainer = PplTrainer::new(&small_networks(), &config, 1).expect("trainer");
        let before = trainer.networks().clone();
        let mut batch = RolloutBatch::zeros(4, 2);
        batch.rewards[3] = f32::INFINITY;
        assert!(matches!(
            trainer.update(&batch),
            Err(TrainerError::Batch(BatchError::NonFinite("rewards")))
        ));
        let tiny = RolloutBatch::zeros(1, 2);
        assert!(matches!(
            trainer.update(&tiny),
            Err(TrainerError::Batch(BatchError::TooSmall { .. }))
        ));
        assert_eq!(trainer.networks(), &before);
        assert_eq!(trainer.iteration(), 0);
    }

    #[test]
    fn a_batch_whose_gradient_overflows_is_skipped_and_counted_and_the_next_one_trains() {
        let config = PpoConfig {
            minibatches: 2,
            epochs: 2,
            ..PpoConfig::default()
        };
        let mut trainer = PplTrainer::new(&small_networks(), &config, 4).expect("trainer");
        let before = trainer.networks().clone();
        let learning_rate = trainer.learning_rate();
        // Finite rewards, so the batch is valid, whose returns overflow to ∞: the advantages
        // (∞ − ∞) and every gradient are NaN.
        let mut batch = crate::bench::synthetic_batch(4, 6, 2);
        batch.rewards.iter_mut().for_each(|r| *r = f32::MAX);
        let stats = trainer.update(&batch).expect("skipped, not an error");
        assert_eq!(stats.skipped_steps, 4);
        assert_eq!(trainer.networks(), &before, "no step on a NaN gradient");
        assert_eq!(trainer.learning_rate(), learning_rate);
        assert!(stats
            .metrics()
            .contains(&("alarms/non_finite_gradient_steps", 4.0)));
        let stats = trainer
            .update(&crate::bench::synthetic_batch(4, 6, 2))
            .expect("a sound batch trains");
        assert_eq!(stats.skipped_steps, 0);
        assert_ne!(trainer.networks(), &before);
        assert!(trainer
            .networks()
            .parameters()
            .iter()
            .all(|p| p.is_finite()));
    }

    #[test]
    fn adaptive_kl_schedule() {
        let config = PpoConfig::default(); // target 0.01, bounds [1e-5, 1e-2]
        assert!(
            (adapt_learning_rate(1e-3, 0.05, &config) - 1e-3 / 1.5).abs() < 1e-12,
            "KL > 2·target: ÷1.5"
        );
        assert!(
            (adapt_learning_rate(1e-3, 0.001, &config) - 1.5e-3).abs() < 1e-12,
            "KL < target/2: ×1.5"
        );
        assert_eq!(
            adapt_learning_rate(1e-3, 0.01, &config),
            1e-3,
            "inside the band"
        );
        assert_eq!(
            adapt_learning_rate(1e-3, 0.0, &config),
            1e-3,
            "zero KL leaves it"
        );
        let (low, high) = (
            f64::from(config.min_learning_rate),
            f64::from(config.max_learning_rate),
        );
        assert_eq!(
            adapt_learning_rate(high, 0.0001, &config),
            high,
            "upper bound"
        );
        assert_eq!(adapt_learning_rate(low, 1.0, &config), low, "lower bound");
        let fixed = PpoConfig {
            desired_kl: 0.0,
            ..PpoConfig::default()
        };
        assert_eq!(adapt_learning_rate(1e-3, 1.0, &fixed), 1e-3, "schedule off");
    }

    #[test]
    fn explained_variance_of_perfect_and_useless_critics() {
        let returns = [1.0, 2.0, 3.0];
        assert_eq!(explained_variance(&returns, &returns), 1.0);
        assert!(explained_variance(&[2.0; 3], &returns).abs() < 1e-12);
    }
}
