//! PPO and estimator-loss hyperparameters (SPEC §4, rsl_rl defaults).

use super::ConfigError;
use serde::{Deserialize, Serialize};

/// How the feature encoder learns (SPEC §4: the paper is silent).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeatureEncoderTraining {
    /// L_z reaches both ẑ and z_l (the default).
    Joint,
    /// z_l is detached in L_z: only ẑ is pulled towards z_l. The critic does not read z_l, so
    /// the feature encoder then gets no gradient and stays a fixed random projection of the
    /// (learning) z_g and z_o.
    DetachTarget,
}

/// The arithmetic of the update's GEMMs (issue 17). Everything else — weights, gradients,
/// Adam's moments, losses and every reduction — is f32 in both.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    /// f32 operands and sums.
    F32,
    /// bf16 operands with f32 sums, as PyTorch's CPU autocast: on the CPU's bf16 instructions
    /// (AVX512-BF16) where it has them, f32 elsewhere (the learner logs which). The default.
    Bf16,
}

/// Which kernels run the update's f32 GEMMs (`ppo.f32_kernels`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum F32Kernels {
    /// The project's AVX2 kernel for the large products on CPUs with AVX2 and no AVX-512,
    /// faer's kernels otherwise (the learner logs which). The default.
    Auto,
    /// faer's kernels only: the anchor the AVX2 kernel is measured against.
    Faer,
}

/// Which samples the mirror loss (`ppo.mirror_loss_coef`) mirrors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MirrorLossSamples {
    /// Every sample, both ways: the policy is pulled towards its own mirror image
    /// (Mittal et al. 2024). The default.
    All,
    /// Only samples commanded left side first (v_y > 0 and |v_y| ≥ |v_x|): their mirror
    /// images are right-side-first states, whose actions are pulled towards the mirror of the
    /// left-side-first action, held constant. A one-way teacher, for a policy that keeps a
    /// skill on its left side that its right side lost; left side first is left as it is.
    LeftSideFirst,
}

impl MirrorLossSamples {
    /// Whether a sample with command (v_x, v_y, …) is mirrored.
    pub fn selects(self, command: &[f32]) -> bool {
        match self {
            Self::All => true,
            Self::LeftSideFirst => command[1] > 0.0 && command[1].abs() >= command[0].abs(),
        }
    }
}

/// PPO hyperparameters and the estimator loss (eq. 7) settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Policy steps per environment per iteration: the length of a worker's chunk. Default 24.
    pub steps_per_env: usize,
    /// Environment steps gathered (in whole chunks, from any workers) before each update.
    /// Default 24576: two chunks from each of the two local workers (256 envs × 24 steps);
    /// minibatches of 6144 keep the adaptive-KL learning rate from collapsing, which it did
    /// with 1536-sample minibatches.
    pub batch_env_steps: usize,
    /// Passes over each batch. Default 5.
    pub epochs: usize,
    /// Minibatches per epoch. Default 4.
    pub minibatches: usize,
    /// Surrogate and value clip ε. Default 0.2.
    pub clip: f32,
    /// Discount γ. Default 0.99.
    pub gamma: f32,
    /// GAE λ. Default 0.95.
    pub lambda: f32,
    /// Entropy bonus coefficient. Default 0.01.
    pub entropy_coef: f32,
    /// Value-loss coefficient. Default 1.0.
    pub value_coef: f32,
    /// Use the clipped value loss. Default true.
    pub clip_value_loss: bool,
    /// Gradient-norm clip. Default 1.0.
    pub max_grad_norm: f32,
    /// Initial Adam learning rate. Default 1e-3.
    pub learning_rate: f32,
    /// Adaptive-KL target; the learning rate is divided (multiplied) by 1.5 when the KL is
    /// above 2× (below ½×) this. 0 disables the schedule. Default 0.01.
    pub desired_kl: f32,
    /// Learning-rate bounds of the adaptive schedule. Defaults 1e-5 and 1e-2.
    pub min_learning_rate: f32,
    /// Upper bound of the adaptive learning rate.
    pub max_learning_rate: f32,
    /// Initial action standard deviation. Default 1.0.
    pub initial_action_std: f32,
    /// Normalise advantages over the whole batch after GAE (rsl_rl default). Default true.
    pub normalize_advantages: bool,
    /// Weight of the estimator loss (eq. 7) added to the PPO loss. Default 1.0.
    pub estimator_loss_coef: f32,
    /// Weight of L_z = MSE(ẑ, z_l) inside eq. 7. The paper weighs the four terms equally
    /// "because the loss components have the same scale"; here they do not: z_l's elements
    /// are ≈ 0.07 in size, so L_z is ≈ 0.003 against L_o's ≈ 0.07, and the actor's gradient
    /// into ẑ outweighs it (cosine(ẑ, z_l) ≈ 0.84 after 1,900 iterations). Default 1.0.
    pub latent_loss_coef: f32,
    /// How the feature encoder learns. Default `joint`.
    pub feature_encoder_training: FeatureEncoderTraining,
    /// Running mean/std normalisation of the network inputs. Default false.
    pub observation_normalizer: bool,
    /// Left–right symmetry augmentation (Mittal et al. 2024, rsl_rl's
    /// `use_data_augmentation`): every batch is extended by the mirror image of each
    /// trajectory ([`crate::symmetry`]), so left and right traversals train as one skill and
    /// each env step gives two samples; the update's cost doubles. Default false.
    pub symmetry_augmentation: bool,
    /// Weight c_m of the left–right mirror loss (Mittal et al. 2024, rsl_rl's
    /// `use_mirror_loss`): c_m · MSE(μ(M s), M μ(s)) over each minibatch, M the mirror of
    /// [`crate::symmetry`], M μ(s) held constant, so that the policy acts on a mirrored
    /// state as the mirror of its action. Unlike `symmetry_augmentation` it adds no samples
    /// to PPO's surrogate, value loss or advantages; it costs one more actor and estimator
    /// pass per minibatch. Default 0 (off).
    pub mirror_loss_coef: f32,
    /// Which samples the mirror loss mirrors; the loss is the mean over those. Default `all`.
    pub mirror_loss_samples: MirrorLossSamples,
    /// The update's GEMM arithmetic: `"f32"` or `"bf16"` (bf16 operands, f32 sums). Default
    /// `"bf16"`, issue 17's rule: on the flat preset it walked (tracking 0.7) in 11.8 min
    /// against f32's 18.1 min, at 1.10× the env steps per second (BENCHMARKS.md, thirteenth
    /// session); a CPU without bf16 instructions runs f32 and says so.
    pub precision: Precision,
    /// Which kernels run the f32 GEMMs of the update (and of a bf16 update on a CPU without
    /// bf16 instructions). Default `"auto"`: the project's AVX2 kernel where the CPU has AVX2
    /// and no AVX-512; `"faer"` keeps faer's kernels everywhere. Results agree to f32
    /// rounding either way; only speed differs.
    pub f32_kernels: F32Kernels,
    /// The collision estimator (eq. 7's L_c): the estimator predicts the collision states ĉ
    /// and the actor and decoder see sigmoid(ĉ). `false` is the paper's "w/o CE" and
    /// baseline variants (Fig. 5): no L_c, and ĉ is taken out of the policy (its last-layer
    /// weights zero, its biases −30, their gradient masked), so the actor and decoder see
    /// sigmoid(−30) ≈ 0 there, as if those inputs were removed. The acting networks keep
    /// their shapes, so deploy, ONNX and eval run either kind unchanged. Default true.
    pub collision_estimator: bool,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            steps_per_env: 24,
            batch_env_steps: 24576,
            epochs: 5,
            minibatches: 4,
            clip: 0.2,
            gamma: 0.99,
            lambda: 0.95,
            entropy_coef: 0.01,
            value_coef: 1.0,
            clip_value_loss: true,
            max_grad_norm: 1.0,
            learning_rate: 1e-3,
            desired_kl: 0.01,
            min_learning_rate: 1e-5,
            max_learning_rate: 1e-2,
            initial_action_std: 1.0,
            normalize_advantages: true,
            estimator_loss_coef: 1.0,
            latent_loss_coef: 1.0,
            feature_encoder_training: FeatureEncoderTraining::Joint,
            observation_normalizer: false,
            symmetry_augmentation: false,
            mirror_loss_coef: 0.0,
            mirror_loss_samples: MirrorLossSamples::All,
            precision: Precision::Bf16,
            f32_kernels: F32Kernels::Auto,
            collision_estimator: true,
        }
    }
}

impl PpoConfig {
    /// Range checks.
    ///
    /// # Errors
    /// [`ConfigError::OutOfRange`] naming the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key: &str, reason: &str| {
            Err(ConfigError::OutOfRange {
                key: format!("ppo.{key}"),
                reason: reason.to_owned(),
            })
        };
        if self.steps_per_env == 0 {
            return bad("steps_per_env", "must be at least 1");
        }
        if self.batch_env_steps == 0 {
            return bad("batch_env_steps", "must be at least 1");
        }
        if self.epochs == 0 || self.minibatches == 0 {
            return bad("minibatches", "epochs and minibatches must be at least 1");
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.lambda) {
            return bad("gamma", "gamma and lambda must lie in [0, 1]");
        }
        if self.learning_rate.is_nan()
            || self.learning_rate <= 0.0
            || self.initial_action_std.is_nan()
            || self.initial_action_std <= 0.0
        {
            return bad(
                "learning_rate",
                "learning rate and initial std must be positive",
            );
        }
        let bounds_ordered = self.min_learning_rate > 0.0
            && self.min_learning_rate <= self.max_learning_rate
            && self.max_learning_rate.is_finite();
        if !bounds_ordered {
            return bad(
                "min_learning_rate",
                "the adaptive schedule's bounds need 0 < min_learning_rate <= max_learning_rate",
            );
        }
        for (key, value) in [("clip", self.clip), ("max_grad_norm", self.max_grad_norm)] {
            if !(value.is_finite() && value > 0.0) {
                return bad(key, "must be finite and positive");
            }
        }
        for (key, value) in [
            ("entropy_coef", self.entropy_coef),
            ("value_coef", self.value_coef),
            ("desired_kl", self.desired_kl),
            ("estimator_loss_coef", self.estimator_loss_coef),
            ("latent_loss_coef", self.latent_loss_coef),
            ("mirror_loss_coef", self.mirror_loss_coef),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return bad(key, "must be finite and non-negative");
            }
        }
        Ok(())
    }
}
