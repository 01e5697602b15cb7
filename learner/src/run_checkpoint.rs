//! The run checkpoint: everything `--resume` needs to continue exactly where it stopped —
//! the trainer's full state (weights, Adam moments, normaliser, learning rate, RNG), the
//! iteration, the policy version, the counters, the run id, and the training distribution
//! ([`TrainingState`]: the curriculum's levels and the recent-episode window) — in one file
//! written atomically (temporary file, fsync, rename), so a crash never leaves a half-written
//! one. The regularization curriculum needs nothing stored: its scale is a function of the
//! policy version.
//!
//! # File layout (little-endian)
//! magic `PPLCKPT1` (8) · format version u32 · run id u64 · iteration u64 · policy version
//! u64 · env steps u64 · wall time f64 (s) · trainer-state length u64 · trainer state ·
//! training-state length u64 · training state (JSON) · CRC-32 of everything before it (u32).
//! Format version 1 (before the training state) is still read, with an empty training state.

use common::wire::{CurriculumLevels, EpisodeStatistics};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};

const MAGIC: [u8; 8] = *b"PPLCKPT1";
const FORMAT_VERSION: u32 = 2;
/// The format without the training state, still readable.
const FORMAT_VERSION_WITHOUT_TRAINING_STATE: u32 = 1;
/// Bytes before the trainer state: magic, version, five counters, the state length.
const FIXED_LEN: usize = 8 + 4 + 8 * 5 + 8;

/// Why a checkpoint could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// The file system refused.
    #[error("checkpoint {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The bytes are not a whole checkpoint of this format.
    #[error("checkpoint {path} is unusable: {reason}")]
    Corrupt {
        /// The file.
        path: String,
        /// What is wrong (truncated, bad checksum, wrong version …).
        reason: String,
    },
}

/// What continues the training distribution across a resume, beside the trainer: where the
/// terrain curriculum stood (workers joining the resumed run draw their levels from it) and
/// the recent-episode window behind the `episode/…` and `curriculum/…` metrics (so they
/// continue without a jump).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingState {
    /// The run's curriculum levels (the sum over its workers).
    #[serde(default)]
    pub curriculum: CurriculumLevels,
    /// The recent-episode window, oldest first.
    #[serde(default)]
    pub episode_window: Vec<EpisodeStatistics>,
}

/// The state of a run between two iterations: the trainer's checkpoint
/// ([`crate::ppo::PplTrainer::checkpoint_bytes`], a safetensors file) plus the run's counters
/// and its [`TrainingState`].
#[derive(Debug, Clone, PartialEq)]
pub struct RunCheckpoint {
    /// The run's id (kept across resumes, so workers stay on the same run).
    pub run_id: u64,
    /// Iterations completed.
    pub iteration: u64,
    /// Policy version published last.
    pub policy_version: u64,
    /// Environment steps consumed so far.
    pub env_steps: u64,
    /// Wall time trained so far (s).
    pub wall_s: f64,
    /// The trainer's own serialised state (opaque here).
    pub trainer_state: Vec<u8>,
    /// The training distribution to continue.
    pub training_state: TrainingState,
}

impl RunCheckpoint {
    /// The file a run's latest checkpoint lives in.
    pub fn latest_path(run_dir: &Path) -> PathBuf {
        run_dir.join("checkpoint.bin")
    }

    /// Serialises the checkpoint.
    pub fn to_bytes(&self) -> Vec<u8> {
        // Plain structs of numbers, strings and maps with string keys: cannot fail.
        let training_state = serde_json::to_vec(&self.training_state).unwrap_or_default();
        let mut out =
            Vec::with_capacity(FIXED_LEN + self.trainer_state.len() + 8 + training_state.len() + 4);
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&self.run_id.to_le_bytes());
        out.extend_from_slice(&self.iteration.to_le_bytes());
        out.extend_from_slice(&self.policy_version.to_le_bytes());
        out.extend_from_slice(&self.env_steps.to_le_bytes());
        out.extend_from_slice(&self.wall_s.to_le_bytes());
        out.extend_from_slice(&(self.trainer_state.len() as u64).to_le_bytes());
        out.extend_from_slice(&self.trainer_state);
        out.extend_from_slice(&(training_state.len() as u64).to_le_bytes());
        out.extend_from_slice(&training_state);
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }

    /// Parses a checkpoint; `path` names it in errors.
    ///
    /// # Errors
    /// [`CheckpointError::Corrupt`] for a truncated file, a bad checksum, bad magic, an
    /// unknown format version or an unreadable training state.
    pub fn from_bytes(bytes: &[u8], path: &str) -> Result<Self, CheckpointError> {
        let corrupt = |reason: String| CheckpointError::Corrupt {
            path: path.to_owned(),
            reason,
        };
        if bytes.len() < FIXED_LEN + 4 {
            return Err(corrupt(format!("truncated: {} bytes", bytes.len())));
        }
        if bytes[..8] != MAGIC {
            return Err(corrupt("not a PPL-rs checkpoint (bad magic)".to_owned()));
        }
        let (body, crc_bytes) = bytes.split_at(bytes.len() - 4);
        let mut word = [0u8; 4];
        word.copy_from_slice(crc_bytes);
        let stored_crc = u32::from_le_bytes(word);
        let u64_at = |offset: usize| -> Option<u64> {
            let field = body.get(offset..offset.checked_add(8)?)?;
            let mut buffer = [0u8; 8];
            buffer.copy_from_slice(field);
            Some(u64::from_le_bytes(buffer))
        };
        let mut version = [0u8; 4];
        version.copy_from_slice(&body[8..12]);
        let version = u32::from_le_bytes(version);
        if version != FORMAT_VERSION && version != FORMAT_VERSION_WITHOUT_TRAINING_STATE {
            return Err(corrupt(format!(
                "format version {version}, expected {FORMAT_VERSION}"
            )));
        }
        let announced = |needed: usize| {
            corrupt(format!(
                "truncated: {} bytes, the header announces {}",
                bytes.len(),
                needed.saturating_add(4)
            ))
        };
        let state_len = u64_at(52).unwrap_or(0) as usize;
        let state_end = FIXED_LEN.saturating_add(state_len);
        let training_state_range = if version == FORMAT_VERSION {
            let training_len = u64_at(state_end).ok_or_else(|| announced(state_end + 8))?;
            let start = state_end + 8;
            start..start.saturating_add(training_len as usize)
        } else {
            state_end..state_end
        };
        if body.len() != training_state_range.end {
            return Err(announced(training_state_range.end));
        }
        let crc = crc32fast::hash(body);
        if crc != stored_crc {
            return Err(corrupt(format!(
                "checksum {crc:#010x} != stored {stored_crc:#010x}"
            )));
        }
        let training_state = if training_state_range.is_empty() {
            TrainingState::default()
        } else {
            serde_json::from_slice(&body[training_state_range])
                .map_err(|e| corrupt(format!("training state: {e}")))?
        };
        let field = |offset| u64_at(offset).unwrap_or(0);
        Ok(Self {
            run_id: field(12),
            iteration: field(20),
            policy_version: field(28),
            env_steps: field(36),
            wall_s: f64::from_bits(field(44)),
            trainer_state: body[FIXED_LEN..state_end].to_vec(),
            training_state,
        })
    }

    /// Writes the checkpoint to `path` atomically.
    ///
    /// # Errors
    /// [`CheckpointError::Io`].
    pub fn write_atomically(&self, path: &Path) -> Result<(), CheckpointError> {
        let io = |source| CheckpointError::Io {
            path: path.display().to_string(),
            source,
        };
        let temporary = path.with_extension("bin.tmp");
        let mut file = std::fs::File::create(&temporary).map_err(io)?;
        file.write_all(&self.to_bytes()).map_err(io)?;
        file.sync_all().map_err(io)?;
        drop(file);
        std::fs::rename(&temporary, path).map_err(io)?;
        Ok(())
    }

    /// Reads the checkpoint at `path`.
    ///
    /// # Errors
    /// [`CheckpointError::Io`] or [`CheckpointError::Corrupt`].
    pub fn read(path: &Path) -> Result<Self, CheckpointError> {
        let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> RunCheckpoint {
        RunCheckpoint {
            run_id: 0xfeed,
            iteration: 12,
            policy_version: 12,
            env_steps: 73_728,
            wall_s: 61.5,
            trainer_state: (0..=255u8).collect(),
            training_state: TrainingState {
                curriculum: CurriculumLevels {
                    env_counts: [("flat_tunnel".to_owned(), vec![3, 1, 4])].into(),
                },
                episode_window: vec![EpisodeStatistics {
                    episodes: 5,
                    return_sum: 2.5,
                    ..Default::default()
                }],
            },
        }
    }

    #[test]
    fn round_trips_through_a_file() {
        let dir = std::env::temp_dir().join(format!("ppl-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = RunCheckpoint::latest_path(&dir);
        sample().write_atomically(&path).expect("write");
        assert_eq!(RunCheckpoint::read(&path).expect("read"), sample());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn every_truncation_and_flip_is_a_clear_error() {
        let bytes = sample().to_bytes();
        for len in 0..bytes.len() {
            let error = RunCheckpoint::from_bytes(&bytes[..len], "x").expect_err("truncated");
            assert!(error.to_string().contains("x is unusable"), "{error}");
        }
        for index in [0, 9, 20, 70, bytes.len() - 1] {
            let mut flipped = bytes.clone();
            flipped[index] ^= 0x10;
            assert!(
                RunCheckpoint::from_bytes(&flipped, "x").is_err(),
                "flip at {index}"
            );
        }
    }

    #[test]
    fn a_version_1_checkpoint_reads_with_an_empty_training_state() {
        // Version 1: the same fields without the training state.
        let current = sample();
        let mut bytes = Vec::new();
        bytes.extend_from_slice(&MAGIC);
        bytes.extend_from_slice(&1u32.to_le_bytes());
        for value in [
            current.run_id,
            current.iteration,
            current.policy_version,
            current.env_steps,
            current.wall_s.to_bits(),
            current.trainer_state.len() as u64,
        ] {
            bytes.extend_from_slice(&value.to_le_bytes());
        }
        bytes.extend_from_slice(&current.trainer_state);
        let crc = crc32fast::hash(&bytes);
        bytes.extend_from_slice(&crc.to_le_bytes());
        let read = RunCheckpoint::from_bytes(&bytes, "v1").expect("a version 1 checkpoint");
        assert_eq!(read.trainer_state, current.trainer_state);
        assert_eq!(read.iteration, current.iteration);
        assert_eq!(read.training_state, TrainingState::default());
    }
}
