//! The wire protocol between workers, learner and deploy (SPEC §6): one versioned envelope
//! and one `encode`/`decode` pair, so the codec can change in this file alone.
//!
//! # Envelope (44 bytes, little-endian)
//!
//! | offset | size | field            |
//! |-------:|-----:|------------------|
//! | 0      | 4    | magic `PPLW`     |
//! | 4      | 2    | format version   |
//! | 6      | 1    | message kind     |
//! | 7      | 1    | reserved (0)     |
//! | 8      | 8    | run id           |
//! | 16     | 4    | sender id        |
//! | 20     | 8    | policy version   |
//! | 28     | 8    | sequence number  |
//! | 36     | 4    | payload length   |
//! | 40     | 4    | payload CRC-32   |
//!
//! The payload follows. Small messages (metrics, control) are JSON; a trajectory chunk is a
//! length-prefixed JSON description (shapes, finished episodes) followed by its arrays as
//! length-prefixed little-endian `f32`/`u8` runs in a fixed order; weights are a safetensors
//! file (see [`crate::nn`]). Decoding untrusted bytes never panics: every defect is a
//! [`WireError`].

use crate::config::MAX_CURRICULUM_LEVELS;
use crate::layout::{COMMAND_DIM, HISTORY_DIM, NUM_JOINTS, PRIVILEGED_DIM, PROPRIO_DIM};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

#[cfg(target_endian = "big")]
compile_error!("the wire format casts f32 slices as little-endian bytes");

/// First four bytes of every message.
pub const MAGIC: [u8; 4] = *b"PPLW";
/// Version of the envelope and payload layouts; bumped on any change.
pub const FORMAT_VERSION: u16 = 3;
/// Envelope length in bytes.
pub const HEADER_LEN: usize = 44;
/// Largest payload accepted (256 MiB): a bound on what a malformed length can make us hold.
pub const MAX_PAYLOAD_BYTES: usize = 256 << 20;

/// Why bytes were refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    /// Fewer bytes than the envelope or the declared payload.
    #[error("truncated message: {needed} bytes needed, {got} present")]
    Truncated {
        /// Bytes the header or a length field asks for.
        needed: usize,
        /// Bytes present.
        got: usize,
    },
    /// Not a PPL-rs message.
    #[error("bad magic bytes {0:?}")]
    BadMagic([u8; 4]),
    /// Written by another version of the protocol.
    #[error("wire format version {got}, this build speaks {expected}")]
    WrongVersion {
        /// Our version.
        expected: u16,
        /// Theirs.
        got: u16,
    },
    /// Unknown message kind byte.
    #[error("unknown message kind {0}")]
    UnknownKind(u8),
    /// The payload does not match its checksum.
    #[error("payload checksum mismatch: header says {expected:#010x}, payload has {got:#010x}")]
    ChecksumMismatch {
        /// CRC-32 in the header.
        expected: u32,
        /// CRC-32 of the bytes received.
        got: u32,
    },
    /// Bytes after the declared payload.
    #[error("{0} trailing bytes after the payload")]
    TrailingBytes(usize),
    /// From a different training run.
    #[error("message of run {got:#018x}, this process belongs to run {expected:#018x}")]
    ForeignRun {
        /// Our run id.
        expected: u64,
        /// The message's.
        got: u64,
    },
    /// The payload parsed but its content is inconsistent (shapes, NaN, lengths).
    #[error("malformed {kind} payload: {reason}")]
    Malformed {
        /// Message kind.
        kind: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// Envelope fields other than the kind and payload bookkeeping.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Header {
    /// Random id of the training run, fixed at its start and kept across resumes.
    pub run_id: u64,
    /// Who sent it: a worker id, or 0 for the learner.
    pub sender_id: u32,
    /// Policy version the content was produced with (weights: the version carried).
    pub policy_version: u64,
    /// Per-sender sequence number, to reveal loss and reordering.
    pub sequence: u64,
}

impl Header {
    /// Refuses a message from another run.
    ///
    /// # Errors
    /// [`WireError::ForeignRun`].
    pub fn expect_run(&self, run_id: u64) -> Result<(), WireError> {
        if self.run_id == run_id {
            Ok(())
        } else {
            Err(WireError::ForeignRun {
                expected: run_id,
                got: self.run_id,
            })
        }
    }
}

/// Statistics of the episodes that finished inside one chunk, summed (the learner averages
/// over a window of chunks).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct EpisodeStatistics {
    /// Episodes that finished.
    pub episodes: u32,
    /// Of which ended by time-out.
    pub timeouts: u32,
    /// Sum of their lengths (policy steps).
    pub length_steps_sum: u64,
    /// Sum of their returns (weighted, dt-scaled rewards).
    pub return_sum: f64,
    /// Sum over episodes of the per-step mean of exp(−4‖v_xy − v_cmd‖²) (unweighted).
    pub tracking_lin_vel_sum: f64,
    /// Per reward term, the sum over episodes of the term's episode total divided by the
    /// episode duration (weighted, per second), by term name.
    pub reward_term_rate_sums: BTreeMap<String, f64>,
    /// Episodes per way of ending (`time_out`, `tilt`, `trunk_contact`, …).
    pub end_counts: BTreeMap<String, u32>,
    /// Episodes per terrain kind and curriculum level (`"<terrain>/<level>"`), when known.
    pub terrain_levels: BTreeMap<String, u32>,
    /// Crawl-course episodes per traversal and curriculum verdict
    /// (`"<traversal>/<promoted|demoted|kept|unjudged>"`): which ways through a course the
    /// policy has learned.
    #[serde(default)]
    pub course_verdicts: BTreeMap<String, u32>,
    /// Per traversal, Σ distance walked along the course over those episodes (m).
    #[serde(default)]
    pub course_walked_m_sums: BTreeMap<String, f64>,
}

impl EpisodeStatistics {
    /// Adds `other` into `self`.
    ///
    /// Counts saturate rather than overflow: a window of hostile chunks can skew the
    /// statistics, never panic or wrap them.
    pub fn merge(&mut self, other: &EpisodeStatistics) {
        self.episodes = self.episodes.saturating_add(other.episodes);
        self.timeouts = self.timeouts.saturating_add(other.timeouts);
        self.length_steps_sum = self.length_steps_sum.saturating_add(other.length_steps_sum);
        self.return_sum += other.return_sum;
        self.tracking_lin_vel_sum += other.tracking_lin_vel_sum;
        for (name, value) in &other.reward_term_rate_sums {
            *self.reward_term_rate_sums.entry(name.clone()).or_default() += value;
        }
        for (name, count) in &other.end_counts {
            let ours = self.end_counts.entry(name.clone()).or_default();
            *ours = ours.saturating_add(*count);
        }
        for (name, count) in &other.terrain_levels {
            let ours = self.terrain_levels.entry(name.clone()).or_default();
            *ours = ours.saturating_add(*count);
        }
        for (name, count) in &other.course_verdicts {
            let ours = self.course_verdicts.entry(name.clone()).or_default();
            *ours = ours.saturating_add(*count);
        }
        for (name, value) in &other.course_walked_m_sums {
            *self.course_walked_m_sums.entry(name.clone()).or_default() += value;
        }
    }

    /// Checks what a chunk of `steps` env steps can hold: at most one finished episode per
    /// step, time-outs and course verdicts among them, finite sums.
    ///
    /// # Errors
    /// The first inconsistency, as a sentence.
    fn check_against(&self, steps: usize) -> Result<(), String> {
        if self.episodes as usize > steps {
            return Err(format!(
                "{} episodes finished in a chunk of {steps} env steps",
                self.episodes
            ));
        }
        if self.timeouts > self.episodes {
            return Err(format!(
                "{} time-outs among {} episodes",
                self.timeouts, self.episodes
            ));
        }
        let sums = [
            ("return_sum", self.return_sum),
            ("tracking_lin_vel_sum", self.tracking_lin_vel_sum),
        ];
        let verdicts = self
            .course_verdicts
            .values()
            .fold(0u64, |sum, &n| sum.saturating_add(u64::from(n)));
        if verdicts > u64::from(self.episodes) {
            return Err(format!(
                "{verdicts} course verdicts among {} episodes",
                self.episodes
            ));
        }
        let terms = self
            .reward_term_rate_sums
            .iter()
            .chain(&self.course_walked_m_sums)
            .map(|(name, &value)| (name.as_str(), value));
        for (name, value) in sums.into_iter().chain(terms) {
            if !value.is_finite() {
                return Err(format!("episode statistic {name} is not finite ({value})"));
            }
        }
        Ok(())
    }
}

/// The terrain curriculum's state over a set of environments: per terrain kind, how many
/// environments train at each level (index = level). Workers send theirs with every chunk,
/// the learner sums the latest of each worker, keeps the sum in its checkpoint and hands it
/// to joining workers in the weights' metadata, so a resumed run or a restarted worker
/// continues at the run's levels instead of level 0.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct CurriculumLevels {
    /// Terrain kind name (`flat_tunnel`, …) → environments at level 0, 1, ….
    pub env_counts: BTreeMap<String, Vec<u32>>,
}

impl CurriculumLevels {
    /// Counts one environment of `kind` at `level`.
    pub fn add(&mut self, kind: &str, level: usize) {
        let counts = self.env_counts.entry(kind.to_owned()).or_default();
        if counts.len() <= level {
            counts.resize(level + 1, 0);
        }
        counts[level] = counts[level].saturating_add(1);
    }

    /// Adds `other`'s counts into `self`.
    pub fn merge(&mut self, other: &CurriculumLevels) {
        for (kind, counts) in &other.env_counts {
            let ours = self.env_counts.entry(kind.clone()).or_default();
            if ours.len() < counts.len() {
                ours.resize(counts.len(), 0);
            }
            for (mine, &theirs) in ours.iter_mut().zip(counts) {
                *mine = mine.saturating_add(theirs);
            }
        }
    }

    /// Environments counted, over every kind.
    pub fn total(&self) -> u64 {
        self.env_counts
            .values()
            .flatten()
            .map(|&n| u64::from(n))
            .sum()
    }

    /// Whether no environment is counted.
    pub fn is_empty(&self) -> bool {
        self.total() == 0
    }

    /// Mean level of `kind`'s environments, or of all when `kind` is `None`; `None` when
    /// none is counted.
    pub fn mean_level(&self, kind: Option<&str>) -> Option<f64> {
        let (mut weighted, mut count) = (0.0, 0u64);
        for (name, counts) in &self.env_counts {
            if kind.is_some_and(|k| k != name) {
                continue;
            }
            for (level, &n) in counts.iter().enumerate() {
                weighted += level as f64 * f64::from(n);
                count += u64::from(n);
            }
        }
        (count > 0).then(|| weighted / count as f64)
    }

    /// A level drawn in proportion to the counts of `key` (a kind, or `"<kind>/<traversal>"`);
    /// `None` when it has none.
    pub fn sample_level(&self, key: &str, rng: &mut impl rand::Rng) -> Option<usize> {
        self.sample_over(|counted| counted == key, rng)
    }

    /// A level of terrain kind `kind` drawn in proportion to its counts over every key of
    /// the kind: `"<kind>"` and each `"<kind>/<traversal>"`; `None` when it has none.
    pub fn sample_kind_level(&self, kind: &str, rng: &mut impl rand::Rng) -> Option<usize> {
        self.sample_over(
            |key| {
                key == kind
                    || key
                        .strip_prefix(kind)
                        .is_some_and(|rest| rest.starts_with('/'))
            },
            rng,
        )
    }

    /// A level drawn in proportion to the summed counts of the keys `include` accepts.
    fn sample_over(
        &self,
        include: impl Fn(&str) -> bool,
        rng: &mut impl rand::Rng,
    ) -> Option<usize> {
        let included = || {
            self.env_counts
                .iter()
                .filter(|(key, _)| include(key))
                .flat_map(|(_, counts)| counts.iter().enumerate())
        };
        let total: u64 = included().map(|(_, &n)| u64::from(n)).sum();
        if total == 0 {
            return None;
        }
        let mut pick = rng.random_range(0..total);
        for (level, &n) in included() {
            if pick < u64::from(n) {
                return Some(level);
            }
            pick -= u64::from(n);
        }
        None
    }

    /// The highest level with a count, over every kind.
    pub fn max_level(&self) -> Option<usize> {
        self.env_counts
            .values()
            .filter_map(|counts| counts.iter().rposition(|&n| n > 0))
            .max()
    }
}

/// T policy steps of N environments from one worker.
///
/// Observation arrays hold T + 1 frames (frame t is what the policy saw before action t;
/// frame T bootstraps the value), step arrays hold T rows; rows are env-major inside a frame
/// (`[t][env][feature]`, flattened). After a done at step t, frame t + 1 already belongs to
/// the new episode and `next_proprio[t]` holds the final o_p of the old one.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TrajectoryChunk {
    /// N.
    pub num_envs: u32,
    /// T.
    pub num_steps: u32,
    /// Privileged-view values per environment and frame in the ground half: 720 polar
    /// ranges, 2160 Cartesian coordinates, 187 elevation-map heights or 512 depth pixels
    /// ([`crate::config::PrivilegedView::half_dims`]), 0 when no scans are taken.
    pub ground_scan_dim: u32,
    /// The same for the space half: 720, 2160, 512, or 0 (the elevation map has none).
    pub space_scan_dim: u32,
    /// o_H, (T+1)×N×210, scaled as [`crate::layout::PROPRIO_SEGMENTS`].
    pub history: Vec<f32>,
    /// Commands, (T+1)×N×3, scaled.
    pub command: Vec<f32>,
    /// Privileged state, (T+1)×N×28, scaled per [`crate::layout::PRIVILEGED_SEGMENTS`].
    pub privileged: Vec<f32>,
    /// Ground half of the privileged view, (T+1)×N×ground_scan_dim (m).
    pub ground_scan: Vec<f32>,
    /// Space half of the privileged view, (T+1)×N×space_scan_dim (m).
    pub space_scan: Vec<f32>,
    /// o_{t+1} (decoder target), T×N×42, scaled.
    pub next_proprio: Vec<f32>,
    /// Sampled actions, T×N×12.
    pub actions: Vec<f32>,
    /// Action means of the acting policy, T×N×12.
    pub action_mean: Vec<f32>,
    /// Action standard deviation of the acting policy, 12.
    pub action_std: Vec<f32>,
    /// log π(a|s) of the acting policy, T×N.
    pub log_prob: Vec<f32>,
    /// Rewards (weighted, dt-scaled), T×N.
    pub rewards: Vec<f32>,
    /// 1 where the episode ended at this step (termination or time-out), T×N.
    pub dones: Vec<u8>,
    /// 1 where it ended by time-out (bootstrapped), T×N.
    pub timeouts: Vec<u8>,
    /// Episodes that finished inside the chunk.
    pub episodes: EpisodeStatistics,
    /// The worker's curriculum at the chunk's end: its environments' levels per terrain kind
    /// (empty on flat ground).
    pub curriculum: CurriculumLevels,
    /// The incarnation of the learner whose weights the chunk was acted with (the
    /// `learner_incarnation` of those weights; 0 when they carried none). A learner refuses
    /// chunks of an earlier incarnation: after a crash and resume, version numbers repeat.
    pub learner_incarnation: u64,
    /// The incarnation of the worker process that sent the chunk (drawn at its start; 0 when
    /// it sends none). With the header's sender id and sequence it names a chunk uniquely: a
    /// learner refuses a sequence number that has arrived before from the same worker process
    /// (a duplicate delivered over two routes; it remembers the newest 64), and a restarted
    /// worker, whose sequence starts again at 1, is told apart from a replay.
    pub worker_incarnation: u64,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ChunkDescription {
    num_envs: u32,
    num_steps: u32,
    ground_scan_dim: u32,
    space_scan_dim: u32,
    episodes: EpisodeStatistics,
    curriculum: CurriculumLevels,
    #[serde(default)]
    learner_incarnation: u64,
    #[serde(default)]
    worker_incarnation: u64,
}

impl TrajectoryChunk {
    /// Checks every array's length against the shapes and every value for finiteness.
    ///
    /// # Errors
    /// [`WireError::Malformed`] naming the first bad field.
    pub fn validate(&self) -> Result<(), WireError> {
        let bad = |reason: String| {
            Err(WireError::Malformed {
                kind: "trajectory",
                reason,
            })
        };
        let n = self.num_envs as usize;
        let t = self.num_steps as usize;
        if n == 0 || t == 0 {
            return bad(format!("empty chunk ({t} steps × {n} envs)"));
        }
        let (ground_dim, space_dim) = (self.ground_scan_dim as usize, self.space_scan_dim as usize);
        let known_view = crate::config::PrivilegedView::ALL
            .iter()
            .any(|view| view.half_dims() == (ground_dim, space_dim));
        if !known_view && (ground_dim, space_dim) != (0, 0) {
            return bad(format!(
                "scan dims {ground_dim} + {space_dim} are no privileged view's (polar point \
                 cloud 720 + 720, Cartesian 2160 + 2160, elevation map 187 + 0, depth images \
                 512 + 512) nor none (0 + 0)"
            ));
        }
        // Header fields are untrusted: every size is computed with checked arithmetic, so a
        // shape whose product overflows is refused instead of wrapping to a length that fits.
        let Some(frames) = (t + 1).checked_mul(n) else {
            return bad(format!("shape {t} steps × {n} envs overflows"));
        };
        let steps = t * n; // ≤ frames
        let floats: [(&str, &[f32], Option<usize>); 11] = [
            ("history", &self.history, frames.checked_mul(HISTORY_DIM)),
            ("command", &self.command, frames.checked_mul(COMMAND_DIM)),
            (
                "privileged",
                &self.privileged,
                frames.checked_mul(PRIVILEGED_DIM),
            ),
            (
                "ground_scan",
                &self.ground_scan,
                frames.checked_mul(ground_dim),
            ),
            (
                "space_scan",
                &self.space_scan,
                frames.checked_mul(space_dim),
            ),
            (
                "next_proprio",
                &self.next_proprio,
                steps.checked_mul(PROPRIO_DIM),
            ),
            ("actions", &self.actions, steps.checked_mul(NUM_JOINTS)),
            (
                "action_mean",
                &self.action_mean,
                steps.checked_mul(NUM_JOINTS),
            ),
            ("action_std", &self.action_std, Some(NUM_JOINTS)),
            ("log_prob", &self.log_prob, Some(steps)),
            ("rewards", &self.rewards, Some(steps)),
        ];
        for (name, values, expected) in floats {
            let Some(expected) = expected else {
                return bad(format!("{name}: shape {t} steps × {n} envs overflows"));
            };
            if values.len() != expected {
                return bad(format!(
                    "{name} has {} values, shape needs {expected}",
                    values.len()
                ));
            }
            if let Some(index) = values.iter().position(|v| !v.is_finite()) {
                return bad(format!("{name}[{index}] is not finite ({})", values[index]));
            }
        }
        if self.action_std.iter().any(|&s| s <= 0.0) {
            return bad("action_std has a non-positive entry".to_owned());
        }
        for (name, flags) in [("dones", &self.dones), ("timeouts", &self.timeouts)] {
            if flags.len() != steps {
                return bad(format!(
                    "{name} has {} values, shape needs {steps}",
                    flags.len()
                ));
            }
            if flags.iter().any(|&f| f > 1) {
                return bad(format!("{name} holds a value other than 0 or 1"));
            }
        }
        if self
            .timeouts
            .iter()
            .zip(&self.dones)
            .any(|(&timeout, &done)| timeout > done)
        {
            return bad("a time-out without a done".to_owned());
        }
        if let Err(reason) = self.episodes.check_against(steps) {
            return bad(reason);
        }
        if self.curriculum.total() > n as u64 {
            return bad(format!(
                "curriculum counts {} environments, the chunk has {n}",
                self.curriculum.total()
            ));
        }
        // A level list longer than the levels that exist is refused even when its extra
        // entries are zeros: they would still be carried into the learner's sum.
        if let Some((kind, counts)) = self
            .curriculum
            .env_counts
            .iter()
            .find(|(_, counts)| counts.len() > MAX_CURRICULUM_LEVELS)
        {
            return bad(format!(
                "curriculum level {} of {kind} is past the largest possible ({})",
                counts.len() - 1,
                MAX_CURRICULUM_LEVELS - 1
            ));
        }
        Ok(())
    }
}

/// Policy weights as a safetensors file (the layout of [`crate::nn`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct WeightsMessage {
    /// The safetensors bytes.
    pub safetensors: Vec<u8>,
}

/// Metrics of one learner iteration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct MetricsMessage {
    /// Learner iteration.
    pub iteration: u64,
    /// Metric values by namespaced name (`losses/value_loss`, `charts/tracking_lin_vel`, …).
    pub values: BTreeMap<String, f64>,
}

/// Run control from the learner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, tag = "command", rename_all = "snake_case")]
pub enum ControlMessage {
    /// Workers finish their current step and exit cleanly.
    Stop {
        /// Why (logged by the receivers).
        reason: String,
    },
}

/// Every message of the protocol.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    /// Worker → learner (boxed: a chunk is far larger than the other messages).
    Trajectory(Box<TrajectoryChunk>),
    /// Learner → workers, deploy.
    Weights(WeightsMessage),
    /// Learner → anyone listening.
    Metrics(MetricsMessage),
    /// Learner → workers.
    Control(ControlMessage),
}

impl Message {
    fn kind_byte(&self) -> u8 {
        match self {
            Message::Trajectory(_) => 1,
            Message::Weights(_) => 2,
            Message::Metrics(_) => 3,
            Message::Control(_) => 4,
        }
    }

    /// Name of the message kind, for logs and counters.
    pub fn kind_name(&self) -> &'static str {
        match self {
            Message::Trajectory(_) => "trajectory",
            Message::Weights(_) => "weights",
            Message::Metrics(_) => "metrics",
            Message::Control(_) => "control",
        }
    }
}

/// Encodes a message with its envelope.
pub fn encode(header: &Header, message: &Message) -> Vec<u8> {
    let mut out = vec![0u8; HEADER_LEN];
    match message {
        Message::Trajectory(chunk) => encode_chunk(chunk, &mut out),
        Message::Weights(weights) => out.extend_from_slice(&weights.safetensors),
        Message::Metrics(metrics) => out.extend_from_slice(&json_bytes(metrics)),
        Message::Control(control) => out.extend_from_slice(&json_bytes(control)),
    }
    seal(header, message.kind_byte(), out)
}

/// Encodes a trajectory chunk without moving it into a [`Message`] (the worker keeps its
/// buffers); the bytes equal those of `encode` with the chunk in a [`Message::Trajectory`].
pub fn encode_trajectory(header: &Header, chunk: &TrajectoryChunk) -> Vec<u8> {
    let mut out = vec![0u8; HEADER_LEN];
    encode_chunk(chunk, &mut out);
    seal(header, 1, out)
}

/// Fills in the envelope of `out`, whose first [`HEADER_LEN`] bytes were reserved for it and
/// whose rest is the payload: the payload is written once, never copied behind a header.
fn seal(header: &Header, kind: u8, mut out: Vec<u8>) -> Vec<u8> {
    let payload = &out[HEADER_LEN..];
    // Payloads are bounded far below 4 GiB by construction (a chunk is tens of MB).
    let payload_len = payload.len() as u32;
    let crc = crc32fast::hash(payload);
    let mut envelope = Vec::with_capacity(HEADER_LEN);
    envelope.extend_from_slice(&MAGIC);
    envelope.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    envelope.push(kind);
    envelope.push(0);
    envelope.extend_from_slice(&header.run_id.to_le_bytes());
    envelope.extend_from_slice(&header.sender_id.to_le_bytes());
    envelope.extend_from_slice(&header.policy_version.to_le_bytes());
    envelope.extend_from_slice(&header.sequence.to_le_bytes());
    envelope.extend_from_slice(&payload_len.to_le_bytes());
    envelope.extend_from_slice(&crc.to_le_bytes());
    out[..HEADER_LEN].copy_from_slice(&envelope);
    out
}

/// Decodes and checks a message: magic, version, kind, length, checksum, then the payload's
/// own consistency (a trajectory is [validated](TrajectoryChunk::validate)).
///
/// # Errors
/// A [`WireError`] for every defect; never panics on any input.
pub fn decode(bytes: &[u8]) -> Result<(Header, Message), WireError> {
    let mut reader = Reader::new(bytes);
    let magic: [u8; 4] = reader.array()?;
    if magic != MAGIC {
        return Err(WireError::BadMagic(magic));
    }
    let version = u16::from_le_bytes(reader.array()?);
    if version != FORMAT_VERSION {
        return Err(WireError::WrongVersion {
            expected: FORMAT_VERSION,
            got: version,
        });
    }
    let [kind, _reserved] = reader.array()?;
    let header = Header {
        run_id: u64::from_le_bytes(reader.array()?),
        sender_id: u32::from_le_bytes(reader.array()?),
        policy_version: u64::from_le_bytes(reader.array()?),
        sequence: u64::from_le_bytes(reader.array()?),
    };
    let payload_len = u32::from_le_bytes(reader.array()?) as usize;
    let expected_crc = u32::from_le_bytes(reader.array()?);
    if payload_len > MAX_PAYLOAD_BYTES {
        return Err(WireError::Malformed {
            kind: "envelope",
            reason: format!("payload of {payload_len} bytes exceeds {MAX_PAYLOAD_BYTES}"),
        });
    }
    let payload = reader.take(payload_len)?;
    if !reader.rest().is_empty() {
        return Err(WireError::TrailingBytes(reader.rest().len()));
    }
    let crc = crc32fast::hash(payload);
    if crc != expected_crc {
        return Err(WireError::ChecksumMismatch {
            expected: expected_crc,
            got: crc,
        });
    }
    let message = match kind {
        1 => Message::Trajectory(Box::new(decode_chunk(payload)?)),
        2 => Message::Weights(WeightsMessage {
            safetensors: payload.to_vec(),
        }),
        3 => Message::Metrics(json_value(payload, "metrics")?),
        4 => Message::Control(json_value(payload, "control")?),
        other => return Err(WireError::UnknownKind(other)),
    };
    Ok((header, message))
}

fn json_bytes<T: Serialize>(value: &T) -> Vec<u8> {
    // Serialising these plain structs (strings, numbers, maps with string keys) cannot fail.
    serde_json::to_vec(value).unwrap_or_default()
}

fn json_value<T: for<'de> Deserialize<'de>>(
    bytes: &[u8],
    kind: &'static str,
) -> Result<T, WireError> {
    serde_json::from_slice(bytes).map_err(|e| WireError::Malformed {
        kind,
        reason: format!("invalid JSON: {e}"),
    })
}

fn put_f32s(out: &mut Vec<u8>, values: &[f32]) {
    out.extend_from_slice(&(values.len() as u32).to_le_bytes());
    out.extend_from_slice(bytemuck::cast_slice(values));
}

fn put_u8s(out: &mut Vec<u8>, values: &[u8]) {
    out.extend_from_slice(&(values.len() as u32).to_le_bytes());
    out.extend_from_slice(values);
}

fn encode_chunk(chunk: &TrajectoryChunk, out: &mut Vec<u8>) {
    let description = json_bytes(&ChunkDescription {
        num_envs: chunk.num_envs,
        num_steps: chunk.num_steps,
        ground_scan_dim: chunk.ground_scan_dim,
        space_scan_dim: chunk.space_scan_dim,
        episodes: chunk.episodes.clone(),
        curriculum: chunk.curriculum.clone(),
        learner_incarnation: chunk.learner_incarnation,
        worker_incarnation: chunk.worker_incarnation,
    });
    let floats: usize = chunk_float_fields(chunk)
        .iter()
        .map(|values| values.len())
        .sum();
    out.reserve(4 + description.len() + 4 * (floats + 11) + 2 * (4 + chunk.dones.len()));
    put_u8s(out, &description);
    for values in chunk_float_fields(chunk) {
        put_f32s(out, values);
    }
    put_u8s(out, &chunk.dones);
    put_u8s(out, &chunk.timeouts);
}

/// The float arrays of a chunk in wire order.
fn chunk_float_fields(chunk: &TrajectoryChunk) -> [&[f32]; 11] {
    [
        &chunk.history,
        &chunk.command,
        &chunk.privileged,
        &chunk.ground_scan,
        &chunk.space_scan,
        &chunk.next_proprio,
        &chunk.actions,
        &chunk.action_mean,
        &chunk.action_std,
        &chunk.log_prob,
        &chunk.rewards,
    ]
}

fn decode_chunk(payload: &[u8]) -> Result<TrajectoryChunk, WireError> {
    let mut reader = Reader::new(payload);
    let description_len = reader.u32_len()?;
    let description: ChunkDescription = json_value(reader.take(description_len)?, "trajectory")?;
    let mut chunk = TrajectoryChunk {
        num_envs: description.num_envs,
        num_steps: description.num_steps,
        ground_scan_dim: description.ground_scan_dim,
        space_scan_dim: description.space_scan_dim,
        episodes: description.episodes,
        curriculum: description.curriculum,
        learner_incarnation: description.learner_incarnation,
        worker_incarnation: description.worker_incarnation,
        ..TrajectoryChunk::default()
    };
    let mut floats = Vec::with_capacity(11);
    for _ in 0..11 {
        let count = reader.u32_len()?;
        let bytes = reader.take(count.checked_mul(4).ok_or(WireError::Truncated {
            needed: usize::MAX,
            got: payload.len(),
        })?)?;
        floats.push(bytemuck::pod_collect_to_vec::<u8, f32>(bytes));
    }
    let mut floats = floats.into_iter();
    let mut next = || floats.next().unwrap_or_default();
    chunk.history = next();
    chunk.command = next();
    chunk.privileged = next();
    chunk.ground_scan = next();
    chunk.space_scan = next();
    chunk.next_proprio = next();
    chunk.actions = next();
    chunk.action_mean = next();
    chunk.action_std = next();
    chunk.log_prob = next();
    chunk.rewards = next();
    let dones_len = reader.u32_len()?;
    chunk.dones = reader.take(dones_len)?.to_vec();
    let timeouts_len = reader.u32_len()?;
    chunk.timeouts = reader.take(timeouts_len)?.to_vec();
    if !reader.rest().is_empty() {
        return Err(WireError::TrailingBytes(reader.rest().len()));
    }
    chunk.validate()?;
    Ok(chunk)
}

/// A bounds-checked cursor over untrusted bytes.
struct Reader<'a> {
    bytes: &'a [u8],
    position: usize,
}

impl<'a> Reader<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        Self { bytes, position: 0 }
    }

    fn take(&mut self, len: usize) -> Result<&'a [u8], WireError> {
        let end = self
            .position
            .checked_add(len)
            .filter(|&end| end <= self.bytes.len())
            .ok_or(WireError::Truncated {
                needed: self.position.saturating_add(len),
                got: self.bytes.len(),
            })?;
        let slice = &self.bytes[self.position..end];
        self.position = end;
        Ok(slice)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], WireError> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(N)?);
        Ok(out)
    }

    fn u32_len(&mut self) -> Result<usize, WireError> {
        Ok(u32::from_le_bytes(self.array()?) as usize)
    }

    fn rest(&self) -> &'a [u8] {
        &self.bytes[self.position..]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn small_chunk(num_envs: u32, num_steps: u32, scan_dim: u32, fill: f32) -> TrajectoryChunk {
        let n = num_envs as usize;
        let t = num_steps as usize;
        let frames = (t + 1) * n;
        let steps = t * n;
        let scan = scan_dim as usize;
        let ramp = |len: usize| {
            (0..len)
                .map(|i| fill + i as f32 * 0.001)
                .collect::<Vec<f32>>()
        };
        let mut dones = vec![0u8; steps];
        let mut timeouts = vec![0u8; steps];
        dones[steps - 1] = 1;
        timeouts[steps - 1] = 1;
        TrajectoryChunk {
            num_envs,
            num_steps,
            ground_scan_dim: scan_dim,
            space_scan_dim: scan_dim,
            history: ramp(frames * HISTORY_DIM),
            command: ramp(frames * COMMAND_DIM),
            privileged: ramp(frames * PRIVILEGED_DIM),
            ground_scan: ramp(frames * scan),
            space_scan: ramp(frames * scan),
            next_proprio: ramp(steps * PROPRIO_DIM),
            actions: ramp(steps * NUM_JOINTS),
            action_mean: ramp(steps * NUM_JOINTS),
            action_std: vec![1.0; NUM_JOINTS],
            log_prob: ramp(steps),
            rewards: ramp(steps),
            dones,
            timeouts,
            episodes: EpisodeStatistics {
                episodes: (steps as u32).min(2),
                timeouts: 1,
                length_steps_sum: 1500,
                return_sum: 3.0,
                tracking_lin_vel_sum: 0.5,
                reward_term_rate_sums: BTreeMap::from([("tracking_lin_vel".to_owned(), 2.5)]),
                end_counts: BTreeMap::from([("time_out".to_owned(), 1), ("tilt".to_owned(), 1)]),
                terrain_levels: BTreeMap::from([("flat/0".to_owned(), 2)]),
                course_verdicts: BTreeMap::from([("forward/kept".to_owned(), 1)]),
                course_walked_m_sums: BTreeMap::from([("forward".to_owned(), 1.5)]),
            },
            curriculum: CurriculumLevels {
                env_counts: BTreeMap::from([("flat_tunnel".to_owned(), vec![0, 0, num_envs])]),
            },
            learner_incarnation: 0x5eed_0000_0000_0001,
            worker_incarnation: 0x0ddb_a110_0000_0002,
        }
    }

    fn header() -> Header {
        Header {
            run_id: 0x0123_4567_89ab_cdef,
            sender_id: 7,
            policy_version: 42,
            sequence: 9,
        }
    }

    #[test]
    fn control_message_golden_bytes() {
        let message = Message::Control(ControlMessage::Stop {
            reason: "done".to_owned(),
        });
        let bytes = encode(&header(), &message);
        let payload = br#"{"command":"stop","reason":"done"}"#;
        let mut expected = Vec::new();
        expected.extend_from_slice(b"PPLW");
        expected.extend_from_slice(&[3, 0, 4, 0]);
        expected.extend_from_slice(&[0xef, 0xcd, 0xab, 0x89, 0x67, 0x45, 0x23, 0x01]);
        expected.extend_from_slice(&[7, 0, 0, 0]);
        expected.extend_from_slice(&[42, 0, 0, 0, 0, 0, 0, 0]);
        expected.extend_from_slice(&[9, 0, 0, 0, 0, 0, 0, 0]);
        expected.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        expected.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
        expected.extend_from_slice(payload);
        assert_eq!(bytes, expected);
        // CRC-32 (IEEE) of the payload, computed independently with Python's zlib.crc32.
        assert_eq!(&bytes[40..44], &0x39b5_5157u32.to_le_bytes());
        assert_eq!(decode(&bytes), Ok((header(), message)));
    }

    #[test]
    fn trajectory_round_trip_with_and_without_scans() {
        for scan_dim in [0, 720] {
            let chunk = small_chunk(3, 2, scan_dim, 0.5);
            let bytes = encode_trajectory(&header(), &chunk);
            let message = Message::Trajectory(Box::new(chunk));
            assert_eq!(bytes, encode(&header(), &message));
            assert_eq!(decode(&bytes), Ok((header(), message)));
        }
    }

    /// Each privileged view's halves travel with their own sizes; shapes of no view are
    /// refused with a message that names the known ones.
    #[test]
    fn every_view_round_trips_and_other_scan_shapes_are_refused() {
        let with_dims = |ground: u32, space: u32| {
            let mut chunk = small_chunk(3, 2, 0, 0.5);
            let frames = 3 * 3;
            chunk.ground_scan_dim = ground;
            chunk.space_scan_dim = space;
            chunk.ground_scan = vec![0.25; frames * ground as usize];
            chunk.space_scan = vec![0.75; frames * space as usize];
            chunk
        };
        for (ground, space) in [(720, 720), (2160, 2160), (187, 0), (512, 512)] {
            let message = Message::Trajectory(Box::new(with_dims(ground, space)));
            let bytes = encode(&header(), &message);
            assert_eq!(
                decode(&bytes),
                Ok((header(), message)),
                "{ground} + {space}"
            );
        }
        for (ground, space) in [(720, 0), (187, 187), (100, 100)] {
            let error = with_dims(ground, space)
                .validate()
                .expect_err("no view's shape");
            assert!(
                error.to_string().contains("elevation map 187 + 0"),
                "{ground} + {space}: {error}"
            );
        }
        // A half whose length does not follow its declared size is refused by name.
        let mut short = with_dims(187, 0);
        short.ground_scan.pop();
        let error = short.validate().expect_err("short ground half");
        assert!(error.to_string().contains("ground_scan"), "{error}");
    }

    #[test]
    fn every_truncation_is_an_error() {
        let bytes = encode(
            &header(),
            &Message::Trajectory(Box::new(small_chunk(2, 1, 0, 0.0))),
        );
        for len in (0..bytes.len())
            .step_by(97)
            .chain([HEADER_LEN - 1, bytes.len() - 1])
        {
            assert!(
                decode(&bytes[..len]).is_err(),
                "prefix of {len} bytes was accepted"
            );
        }
    }

    #[test]
    fn defects_are_named() {
        let good = encode(
            &header(),
            &Message::Trajectory(Box::new(small_chunk(2, 1, 0, 0.0))),
        );
        let mut bad_magic = good.clone();
        bad_magic[0] = b'X';
        assert!(matches!(decode(&bad_magic), Err(WireError::BadMagic(_))));
        let mut bad_version = good.clone();
        bad_version[4] = 9;
        assert!(matches!(
            decode(&bad_version),
            Err(WireError::WrongVersion { got: 9, .. })
        ));
        let mut bad_kind = good.clone();
        bad_kind[6] = 77;
        assert!(decode(&bad_kind).is_err());
        let mut flipped = good.clone();
        let last = flipped.len() - 1;
        flipped[last] ^= 1;
        assert!(matches!(
            decode(&flipped),
            Err(WireError::ChecksumMismatch { .. })
        ));
        let mut trailing = good.clone();
        trailing.push(0);
        assert!(matches!(
            decode(&trailing),
            Err(WireError::TrailingBytes(1))
        ));
        let (decoded, _) = decode(&good).expect("good message");
        assert!(matches!(
            decoded.expect_run(1),
            Err(WireError::ForeignRun { .. })
        ));
        assert!(decoded.expect_run(header().run_id).is_ok());
    }

    #[test]
    fn non_finite_values_are_refused() {
        let mut chunk = small_chunk(2, 1, 0, 0.0);
        chunk.rewards[1] = f32::NAN;
        let bytes = encode(&header(), &Message::Trajectory(Box::new(chunk)));
        match decode(&bytes) {
            Err(WireError::Malformed { reason, .. }) => assert!(reason.contains("rewards[1]")),
            other => panic!("NaN accepted: {other:?}"),
        }
    }

    #[test]
    fn curriculum_levels_count_merge_and_sample() {
        let mut levels = CurriculumLevels::default();
        for level in [0, 2, 2, 2] {
            levels.add("flat_tunnel", level);
        }
        levels.add("stairs_up", 1);
        assert_eq!(levels.env_counts["flat_tunnel"], vec![1, 0, 3]);
        assert_eq!(levels.total(), 5);
        assert_eq!(levels.max_level(), Some(2));
        assert_eq!(levels.mean_level(Some("flat_tunnel")), Some(1.5));
        assert_eq!(levels.mean_level(None), Some(7.0 / 5.0));
        assert_eq!(levels.mean_level(Some("slope_up")), None);
        let mut sum = levels.clone();
        sum.merge(&levels);
        assert_eq!(sum.env_counts["flat_tunnel"], vec![2, 0, 6]);
        // Draws follow the counts: level 2 three times as often as level 0, never level 1.
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut drawn = [0u32; 3];
        for _ in 0..4000 {
            let level = levels
                .sample_level("flat_tunnel", &mut rng)
                .expect("a level");
            drawn[level] += 1;
        }
        assert_eq!(drawn[1], 0);
        let ratio = f64::from(drawn[2]) / f64::from(drawn[0]);
        assert!((2.6..3.4).contains(&ratio), "{drawn:?}");
        assert_eq!(levels.sample_level("slope_up", &mut rng), None);
        // Over a kind's keys with and without a traversal, and no other kind's.
        let mut by_traversal = CurriculumLevels::default();
        by_traversal.add("flat_tunnel/forward", 4);
        by_traversal.add("flat_tunnel/backward", 6);
        by_traversal.add("flat_tunnel_long/forward", 9);
        by_traversal.add("slope_up", 1);
        let drawn: Vec<usize> = (0..200)
            .filter_map(|_| by_traversal.sample_kind_level("flat_tunnel", &mut rng))
            .collect();
        assert_eq!(drawn.len(), 200);
        assert!(drawn.iter().all(|l| *l == 4 || *l == 6));
        assert!(drawn.contains(&4) && drawn.contains(&6));
        assert_eq!(
            by_traversal.sample_kind_level("slope_up", &mut rng),
            Some(1)
        );
        assert_eq!(by_traversal.sample_kind_level("stairs_up", &mut rng), None);
    }

    #[test]
    fn a_curriculum_larger_than_the_chunk_or_past_the_last_level_is_refused() {
        let mut chunk = small_chunk(2, 1, 0, 0.0);
        chunk.curriculum.add("flat_tunnel", 0);
        let error = chunk
            .validate()
            .expect_err("three envs counted in a chunk of two");
        assert!(error.to_string().contains("curriculum counts 3"), "{error}");
        // Counts per kind and traversal are environments too.
        let mut chunk = small_chunk(2, 1, 0, 0.0);
        chunk.curriculum = CurriculumLevels::default();
        chunk.curriculum.add("flat_tunnel/forward", 1);
        chunk.curriculum.add("slope_up/backward", 2);
        chunk.validate().expect("two envs");
        chunk.curriculum.add("stairs_up/forward", 0);
        let error = chunk
            .validate()
            .expect_err("three envs counted in a chunk of two");
        assert!(error.to_string().contains("curriculum counts 3"), "{error}");
        let mut chunk = small_chunk(2, 1, 0, 0.0);
        chunk.curriculum = CurriculumLevels::default();
        chunk.curriculum.add("flat_tunnel", MAX_CURRICULUM_LEVELS);
        let error = chunk.validate().expect_err("level 32");
        assert!(error.to_string().contains("curriculum level 32"), "{error}");
    }

    #[test]
    fn inconsistent_shapes_are_refused() {
        let mut chunk = small_chunk(2, 1, 0, 0.0);
        chunk.actions.pop();
        assert!(chunk.validate().is_err());
        let mut chunk = small_chunk(2, 1, 0, 0.0);
        chunk.timeouts[0] = 1;
        assert!(chunk.validate().is_err(), "time-out without done");
    }

    /// A chunk description whose shape fields are hostile, behind a valid envelope.
    fn resealed_with_description(description: &str) -> Vec<u8> {
        let chunk = small_chunk(2, 2, 0, 0.0);
        let mut out = vec![0u8; HEADER_LEN];
        encode_chunk(&chunk, &mut out);
        // Replace the description (u32 length + JSON) at the payload's start.
        let old_len =
            u32::from_le_bytes(out[HEADER_LEN..HEADER_LEN + 4].try_into().expect("4 bytes"))
                as usize;
        let mut body = vec![0u8; HEADER_LEN];
        put_u8s(&mut body, description.as_bytes());
        body.extend_from_slice(&out[HEADER_LEN + 4 + old_len..]);
        seal(&header(), 1, body)
    }

    #[test]
    fn shapes_whose_sizes_overflow_are_refused_not_wrapped() {
        let statistics = r#""episodes":{"episodes":0,"timeouts":0,"length_steps_sum":0,"return_sum":0.0,"tracking_lin_vel_sum":0.0,"reward_term_rate_sums":{},"end_counts":{},"terrain_levels":{}},"curriculum":{"env_counts":{}}"#;
        for (num_envs, num_steps) in [
            (u32::MAX, u32::MAX),
            (u32::MAX, 1),
            (1, u32::MAX),
            (1 << 31, 1 << 31),
        ] {
            let description = format!(
                r#"{{"num_envs":{num_envs},"num_steps":{num_steps},"ground_scan_dim":0,"space_scan_dim":0,{statistics}}}"#
            );
            let error = decode(&resealed_with_description(&description))
                .expect_err("a hostile shape is refused");
            let WireError::Malformed {
                kind: "trajectory",
                reason,
            } = &error
            else {
                panic!("{error}");
            };
            assert!(
                reason.contains("overflows") || reason.contains("shape needs"),
                "refused for the shape, not the JSON: {reason}"
            );
        }
        // The same description with the chunk's true shape decodes: the JSON above is valid.
        let description = format!(
            r#"{{"num_envs":2,"num_steps":2,"ground_scan_dim":0,"space_scan_dim":0,{statistics}}}"#
        );
        assert!(decode(&resealed_with_description(&description)).is_ok());
    }

    #[test]
    fn hostile_episode_statistics_are_refused_and_merges_saturate() {
        let mut chunk = small_chunk(2, 2, 0, 0.0);
        chunk.episodes.episodes = 5; // 4 env steps
        assert!(chunk.validate().is_err());
        let mut chunk = small_chunk(2, 2, 0, 0.0);
        chunk.episodes.timeouts = 3;
        assert!(chunk.validate().is_err());
        let mut chunk = small_chunk(2, 2, 0, 0.0);
        chunk.episodes.return_sum = f64::NAN;
        assert!(chunk.validate().is_err());
        let mut chunk = small_chunk(2, 2, 0, 0.0);
        chunk
            .episodes
            .reward_term_rate_sums
            .insert("collision_body".to_owned(), f64::INFINITY);
        assert!(chunk.validate().is_err());
        let mut chunk = small_chunk(2, 2, 0, 0.0);
        chunk
            .curriculum
            .env_counts
            .insert("flat_tunnel".to_owned(), vec![0; MAX_CURRICULUM_LEVELS + 1]);
        assert!(chunk.validate().is_err());
        // More course verdicts than finished episodes, or a non-finite distance walked.
        let mut chunk = small_chunk(2, 2, 0, 0.0);
        chunk.episodes.episodes = 1;
        chunk
            .episodes
            .course_verdicts
            .insert("forward/promoted".to_owned(), 2);
        assert!(chunk.validate().is_err());
        let mut chunk = small_chunk(2, 2, 0, 0.0);
        chunk
            .episodes
            .course_walked_m_sums
            .insert("forward".to_owned(), f64::NAN);
        assert!(chunk.validate().is_err());

        let huge = EpisodeStatistics {
            episodes: u32::MAX,
            timeouts: u32::MAX,
            length_steps_sum: u64::MAX,
            end_counts: BTreeMap::from([("tilt".to_owned(), u32::MAX)]),
            course_verdicts: BTreeMap::from([("forward/kept".to_owned(), u32::MAX)]),
            ..EpisodeStatistics::default()
        };
        let mut window = huge.clone();
        window.merge(&huge);
        assert_eq!(window.episodes, u32::MAX);
        assert_eq!(window.length_steps_sum, u64::MAX);
        assert_eq!(window.end_counts["tilt"], u32::MAX);
        assert_eq!(window.course_verdicts["forward/kept"], u32::MAX);
    }

    proptest! {
        #[test]
        fn metrics_round_trip(iteration in any::<u64>(), value in -1e12f64..1e12, sequence in any::<u64>()) {
            let message = Message::Metrics(MetricsMessage {
                iteration,
                values: BTreeMap::from([("losses/value_loss".to_owned(), value)]),
            });
            let header = Header { sequence, ..header() };
            let decoded = decode(&encode(&header, &message));
            prop_assert_eq!(decoded, Ok((header, message)));
        }

        #[test]
        fn chunk_round_trip(num_envs in 1u32..4, num_steps in 1u32..4, fill in -10f32..10.0) {
            let message = Message::Trajectory(Box::new(small_chunk(num_envs, num_steps, 0, fill)));
            prop_assert_eq!(decode(&encode(&header(), &message)), Ok((header(), message)));
        }

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            let _ = decode(&bytes);
        }

        /// Hostile bodies behind valid envelopes (checksum and length recomputed), so the
        /// payload decoders themselves are reached, for every message kind.
        #[test]
        fn hostile_payloads_in_valid_envelopes_never_panic(
            kind in 1u8..=5,
            payload in proptest::collection::vec(any::<u8>(), 0..400),
        ) {
            let mut bytes = vec![0u8; HEADER_LEN];
            bytes.extend_from_slice(&payload);
            let _ = decode(&seal(&header(), kind, bytes));
        }

        /// A valid trajectory with one payload byte changed and the envelope resealed: every
        /// length, count and JSON field of the body is reachable.
        #[test]
        fn resealed_corrupted_chunks_never_panic(position in 0usize..8000, value in any::<u8>()) {
            let bytes = encode(&header(), &Message::Trajectory(Box::new(small_chunk(2, 2, 0, 0.0))));
            let mut body = bytes[..HEADER_LEN].to_vec();
            body.iter_mut().for_each(|b| *b = 0);
            let mut payload = bytes[HEADER_LEN..].to_vec();
            let index = position % payload.len();
            payload[index] = value;
            body.extend_from_slice(&payload);
            let _ = decode(&seal(&header(), 1, body));
        }

        #[test]
        fn corrupted_messages_never_panic(position in 0usize..4000, value in any::<u8>()) {
            let mut bytes = encode(&header(), &Message::Trajectory(Box::new(small_chunk(2, 1, 0, 0.0))));
            let index = position % bytes.len();
            bytes[index] = value;
            let _ = decode(&bytes);
        }
    }
}
