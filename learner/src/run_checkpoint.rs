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

    /// Writes the checkpoint to `path` atomically, replacing what was there (one generation).
    ///
    /// # Errors
    /// [`CheckpointError::Io`].
    pub fn write_atomically(&self, path: &Path) -> Result<(), CheckpointError> {
        self.write_keeping_generations(path, 1)
    }

    /// Where generation `generation` of `latest`'s checkpoints lies: `latest` itself for 0,
    /// `checkpoint.{generation}.bin` beside it for the older ones.
    pub fn generation_path(latest: &Path, generation: usize) -> PathBuf {
        if generation == 0 {
            return latest.to_path_buf();
        }
        let stem = latest
            .file_stem()
            .map_or_else(|| "checkpoint".into(), |s| s.to_string_lossy());
        latest.with_file_name(format!("{stem}.{generation}.bin"))
    }

    /// Writes the checkpoint to `path` atomically and keeps `generations` checkpoints in all:
    /// the one `path` held becomes generation 1, generation k becomes k + 1, and the oldest
    /// beyond `generations` is dropped. The new file is complete on disk before any older one
    /// moves, and `path` always holds a whole checkpoint.
    ///
    /// # Errors
    /// [`CheckpointError::Io`].
    pub fn write_keeping_generations(
        &self,
        path: &Path,
        generations: usize,
    ) -> Result<(), CheckpointError> {
        let io = |path: &Path| {
            let path = path.display().to_string();
            move |source| CheckpointError::Io { path, source }
        };
        let temporary = path.with_extension("bin.tmp");
        let mut file = std::fs::File::create(&temporary).map_err(io(&temporary))?;
        file.write_all(&self.to_bytes()).map_err(io(&temporary))?;
        file.sync_all().map_err(io(&temporary))?;
        drop(file);
        if generations > 1 && path.exists() {
            for generation in (1..generations - 1).rev() {
                let older = Self::generation_path(path, generation);
                if older.exists() {
                    let target = Self::generation_path(path, generation + 1);
                    std::fs::rename(&older, &target).map_err(io(&older))?;
                }
            }
            // A second name for the current file (a copy where links are not supported),
            // so that `path` is never missing.
            let previous = Self::generation_path(path, 1);
            let _ = std::fs::remove_file(&previous);
            if std::fs::hard_link(path, &previous).is_err() {
                std::fs::copy(path, &previous).map_err(io(&previous))?;
            }
        }
        std::fs::rename(&temporary, path).map_err(io(path))?;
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
    fn older_generations_are_kept_and_the_oldest_dropped() {
        let dir = std::env::temp_dir().join(format!("ppl-ckpt-gen-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = RunCheckpoint::latest_path(&dir);
        let at = |iteration| RunCheckpoint {
            iteration,
            ..sample()
        };
        for iteration in 1..=5 {
            at(iteration)
                .write_keeping_generations(&path, 3)
                .expect("write");
        }
        let iteration_of = |generation| {
            RunCheckpoint::read(&RunCheckpoint::generation_path(&path, generation))
                .map(|c| c.iteration)
                .ok()
        };
        assert_eq!(
            (0..4).map(iteration_of).collect::<Vec<_>>(),
            vec![Some(5), Some(4), Some(3), None]
        );
        assert_eq!(
            RunCheckpoint::generation_path(&path, 2),
            dir.join("checkpoint.2.bin")
        );
        // One generation: the file is replaced and nothing else appears.
        let single = dir.join("single");
        std::fs::create_dir_all(&single).expect("dir");
        let single_path = RunCheckpoint::latest_path(&single);
        at(1).write_atomically(&single_path).expect("write");
        at(2).write_atomically(&single_path).expect("write");
        assert_eq!(std::fs::read_dir(&single).expect("list").count(), 1);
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
