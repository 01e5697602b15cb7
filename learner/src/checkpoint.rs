//! Trainer checkpoints: weights, Adam state, normaliser, learning rate, iteration and RNG in
//! one safetensors file, so that training resumes bit-exactly.
//!
//! The file is the weights file of [`common::nn`] (`contents` = `ppl_networks`, loadable in
//! PyTorch the same way) plus the tensors `optimizer.first_moment` and
//! `optimizer.second_moment` (flat, in parameter order) and the metadata keys
//! `learning_rate`, `iteration`, `adam_step`, `rng_seed`, `rng_stream`, `rng_word_position`
//! and `ppo_config` (JSON, for the record).

use crate::optim::AdamState;
use crate::ppo::{ComputeOptions, PplTrainer, TrainerError};
use common::config::PpoConfig;
use common::nn::{PplNetworks, TensorFile};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const FIRST_MOMENT: &str = "optimizer.first_moment";
const SECOND_MOMENT: &str = "optimizer.second_moment";

fn metadata<T: std::str::FromStr>(file: &TensorFile, key: &'static str) -> Result<T, TrainerError>
where
    T::Err: std::fmt::Display,
{
    let text = file.metadata.get(key).ok_or(TrainerError::Checkpoint {
        key,
        message: "missing".into(),
    })?;
    text.parse().map_err(|e: T::Err| TrainerError::Checkpoint {
        key,
        message: e.to_string(),
    })
}

impl PplTrainer {
    /// The full training state as safetensors bytes (write them atomically).
    ///
    /// # Errors
    /// Never for a consistent trainer; see [`TensorFile::to_bytes`].
    pub fn checkpoint_bytes(&self) -> Result<Vec<u8>, TrainerError> {
        let (networks, adam_state, learning_rate, iteration, rng, normalizer) = self.state_parts();
        let mut file = networks.to_tensor_file(normalizer);
        let count = adam_state.first_moment.len();
        file.insert(FIRST_MOMENT, vec![count], adam_state.first_moment.clone());
        file.insert(SECOND_MOMENT, vec![count], adam_state.second_moment.clone());
        let seed: String = rng.get_seed().iter().map(|b| format!("{b:02x}")).collect();
        for (key, value) in [
            ("learning_rate", format!("{learning_rate:e}")),
            ("iteration", iteration.to_string()),
            ("adam_step", adam_state.step.to_string()),
            ("rng_seed", seed),
            ("rng_stream", rng.get_stream().to_string()),
            ("rng_word_position", rng.get_word_pos().to_string()),
            (
                "ppo_config",
                serde_json::to_string(self.config()).unwrap_or_default(),
            ),
        ] {
            file.metadata.insert(key.into(), value);
        }
        Ok(file.to_bytes()?)
    }

    /// A trainer resumed from [`PplTrainer::checkpoint_bytes`], with `config` for the PPO
    /// settings (a resumed run may change them; the stored copy is informational).
    ///
    /// # Errors
    /// [`TrainerError::Weights`] for a damaged or foreign file, [`TrainerError::Checkpoint`]
    /// for missing or invalid training state.
    pub fn from_checkpoint(
        bytes: &[u8],
        config: &PpoConfig,
        compute: ComputeOptions,
    ) -> Result<Self, TrainerError> {
        let mut file = TensorFile::from_bytes(bytes)?;
        let (networks, normalizer) = PplNetworks::from_tensor_file(&mut file)?;
        let count = networks.parameters().len();
        let first_moment = file.take(FIRST_MOMENT, &[count])?;
        let second_moment = file.take(SECOND_MOMENT, &[count])?;
        let adam_state = AdamState {
            first_moment,
            second_moment,
            step: metadata(&file, "adam_step")?,
        };
        let learning_rate: f64 = metadata(&file, "learning_rate")?;
        let iteration: u64 = metadata(&file, "iteration")?;
        let seed_text: String = metadata(&file, "rng_seed")?;
        let mut seed = [0u8; 32];
        if seed_text.len() != 64 {
            return Err(TrainerError::Checkpoint {
                key: "rng_seed",
                message: "expected 64 hex digits".into(),
            });
        }
        for (i, byte) in seed.iter_mut().enumerate() {
            *byte = u8::from_str_radix(&seed_text[2 * i..2 * i + 2], 16).map_err(|e| {
                TrainerError::Checkpoint {
                    key: "rng_seed",
                    message: e.to_string(),
                }
            })?;
        }
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(metadata(&file, "rng_stream")?);
        rng.set_word_pos(metadata(&file, "rng_word_position")?);
        Self::from_parts(
            config,
            networks,
            adam_state,
            learning_rate,
            iteration,
            rng,
            normalizer,
            compute,
        )
    }
}
