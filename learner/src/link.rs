//! The learner's side of the bus: trajectory chunks in, weights, metrics and run control out,
//! worker liveliness watched (SPEC §6). Every received message is decoded and checked here;
//! what is refused is logged and counted, never fatal.

use common::bus::{zenoh_error, LinkError};
use common::keys::RunKeys;
use common::wire::{
    self, ControlMessage, Header, Message, MetricsMessage, TrajectoryChunk, WeightsMessage,
    WireError,
};
use std::collections::{BTreeMap, BTreeSet};
use std::ops::RangeInclusive;
use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Duration;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::query::Queryable;
use zenoh::sample::{Sample, SampleKind};
use zenoh::{Session, Wait};

/// What the learner refused or noticed, by cause.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ReceiveCounters {
    /// Chunks accepted into a batch.
    pub accepted: u64,
    /// Messages that failed to decode (truncated, bad checksum, bad shapes, NaN …).
    pub malformed: u64,
    /// Messages of another run.
    pub foreign_run: u64,
    /// Chunks outside the accepted policy versions: older than the lag bound, or newer than
    /// the learner's own (weights of a learner that died after its last checkpoint).
    pub stale: u64,
    /// Chunks missing by sequence number (lost in transit).
    pub lost: u64,
    /// Messages of a kind that does not belong on the trajectory key.
    pub unexpected_kind: u64,
    /// Chunks of another shape than the run's: another `ppo.steps_per_env`, or scans where
    /// the run takes none or none where it takes them (a worker started with another
    /// configuration): they cannot join a batch, so they are refused here.
    pub wrong_length: u64,
    /// Chunks acted with the weights of another learner incarnation (one that crashed
    /// before this one resumed): their version numbers may equal ours with other weights.
    pub previous_learner: u64,
    /// Chunks whose sequence number the same worker process already sent: a second delivery
    /// (two routes in a mesh, a replay), refused so that no transition is counted twice.
    pub duplicate: u64,
    /// Chunks accepted, by sending worker: which workers feed the run (a worker cut off by a
    /// partition stops counting, and counts again once it has rejoined).
    pub accepted_by_worker: BTreeMap<u32, u64>,
}

/// How many of a worker process's newest sequence numbers [`ChunkSequences`] remembers: a
/// chunk later than this behind the newest cannot be told from a second delivery.
pub const SEQUENCE_WINDOW: u64 = 64;

/// The sequence numbers seen from each worker id, by worker process (incarnation): what
/// tells a lost chunk, a late one, a second delivery and a restarted worker apart. One worker
/// process per id is assumed (two live processes sharing an id reset each other's record).
#[derive(Debug, Clone, Default)]
pub struct ChunkSequences {
    by_worker: BTreeMap<u32, SeenSequences>,
}

/// One worker process's newest sequence number and which of the [`SEQUENCE_WINDOW`] before
/// it have arrived (bit k: `newest − k`).
#[derive(Debug, Clone, Copy)]
struct SeenSequences {
    worker_incarnation: u64,
    newest: u64,
    seen: u64,
}

/// What a chunk's sequence number says about it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SequenceNote {
    /// The newest from its worker process, `skipped` sequence numbers after the previous
    /// newest (lost, unless they arrive late).
    Newest {
        /// Sequence numbers jumped over.
        skipped: u64,
    },
    /// Earlier than the newest, arriving for the first time: one counted as skipped before.
    Late,
}

impl ChunkSequences {
    /// Notes a chunk of `sequence` from worker `worker_id`'s process `worker_incarnation`.
    ///
    /// # Errors
    /// [`Refusal::Duplicate`] when that process's `sequence` has arrived before (a second
    /// delivery, a replay), or lies more than [`SEQUENCE_WINDOW`] behind its newest, too far
    /// back to tell. A worker that sends no incarnation (0) cannot be told from its own
    /// restart: a sequence number not above its newest then starts it afresh, never refused.
    pub fn note(
        &mut self,
        worker_id: u32,
        worker_incarnation: u64,
        sequence: u64,
    ) -> Result<SequenceNote, Refusal> {
        let fresh = SeenSequences {
            worker_incarnation,
            newest: sequence,
            seen: 1,
        };
        let Some(record) = self.by_worker.get_mut(&worker_id) else {
            self.by_worker.insert(worker_id, fresh);
            return Ok(SequenceNote::Newest { skipped: 0 });
        };
        // Another incarnation is a restarted worker process under the same id: it numbers
        // its chunks from 1 again, and nothing before it was lost.
        if record.worker_incarnation != worker_incarnation {
            *record = fresh;
            return Ok(SequenceNote::Newest { skipped: 0 });
        }
        if sequence > record.newest {
            let skipped = sequence - record.newest - 1;
            let shift = sequence - record.newest;
            record.seen = if shift >= SEQUENCE_WINDOW {
                1
            } else {
                (record.seen << shift) | 1
            };
            record.newest = sequence;
            return Ok(SequenceNote::Newest { skipped });
        }
        if worker_incarnation == 0 {
            *record = fresh;
            return Ok(SequenceNote::Newest { skipped: 0 });
        }
        let behind = record.newest - sequence;
        if behind < SEQUENCE_WINDOW && record.seen & (1 << behind) == 0 {
            record.seen |= 1 << behind;
            return Ok(SequenceNote::Late);
        }
        Err(Refusal::Duplicate {
            worker_id,
            sequence,
            last: record.newest,
        })
    }
}

/// A chunk that passed every check.
#[derive(Debug, Clone)]
pub struct ReceivedChunk {
    /// Sending worker.
    pub worker_id: u32,
    /// Policy version the worker acted with (the oldest one inside the chunk).
    pub policy_version: u64,
    /// The data.
    pub chunk: TrajectoryChunk,
}

/// The newest message waiting for a [`Broadcaster`]'s thread, and whether it should end.
#[derive(Default)]
struct BroadcastSlot {
    newest: Option<Vec<u8>>,
    closing: bool,
}

/// Puts messages on one key from a thread of its own: a put that must not be
/// dropped blocks under congestion (behind a wedged peer, until Zenoh closes that link), and
/// the training loop must not block with it. Only the newest message is kept: one not yet sent
/// when a newer one comes is replaced by it, since weights and stop messages are worth only
/// their newest value (and a late joiner asks the queryable for the weights anyway).
struct Broadcaster {
    slot: Arc<(Mutex<BroadcastSlot>, Condvar)>,
    thread: Option<JoinHandle<()>>,
}

impl Broadcaster {
    /// Starts the thread that owns `publisher`; `what` names the messages in its logs.
    fn start(publisher: Publisher<'static>, what: &'static str) -> Result<Self, LinkError> {
        let slot: Arc<(Mutex<BroadcastSlot>, Condvar)> = Arc::default();
        let shared = Arc::clone(&slot);
        let thread = std::thread::Builder::new()
            .name(format!("publish-{what}"))
            .spawn(move || {
                let (lock, wake) = &*shared;
                loop {
                    let bytes = {
                        let mut slot = lock.lock().unwrap_or_else(PoisonError::into_inner);
                        while slot.newest.is_none() && !slot.closing {
                            slot = wake.wait(slot).unwrap_or_else(PoisonError::into_inner);
                        }
                        match slot.newest.take() {
                            Some(bytes) => bytes,
                            None => return,
                        }
                    };
                    if let Err(error) = publisher.put(bytes).wait() {
                        tracing::warn!(%error, what, "could not publish");
                    }
                }
            })
            .map_err(|error| LinkError::Thread(format!("the {what} publisher: {error}")))?;
        Ok(Self {
            slot,
            thread: Some(thread),
        })
    }

    /// Hands `bytes` to the thread, replacing a message it has not sent yet.
    fn send(&self, bytes: Vec<u8>) {
        let (lock, wake) = &*self.slot;
        lock.lock().unwrap_or_else(PoisonError::into_inner).newest = Some(bytes);
        wake.notify_one();
    }

    /// Sends what is waiting, then ends the thread.
    fn finish(&mut self) {
        let (lock, wake) = &*self.slot;
        lock.lock().unwrap_or_else(PoisonError::into_inner).closing = true;
        wake.notify_one();
        if let Some(thread) = self.thread.take() {
            if thread.join().is_err() {
                tracing::warn!("a publishing thread panicked");
            }
        }
    }
}

impl Drop for Broadcaster {
    fn drop(&mut self) {
        self.finish();
    }
}

/// The learner's Zenoh entities.
pub struct LearnerLink {
    // The broadcasters come first so that they are dropped, flushing their last message,
    // before the session closes.
    weights_broadcaster: Broadcaster,
    control_broadcaster: Broadcaster,
    session: Session,
    run_id: u64,
    metrics_publisher: Publisher<'static>,
    latest_weights: Arc<Mutex<Option<Vec<u8>>>>,
    _weights_queryable: Queryable<()>,
    trajectories: Subscriber<FifoChannelHandler<Sample>>,
    liveliness: Subscriber<FifoChannelHandler<Sample>>,
    live_workers: BTreeSet<u32>,
    sequences: ChunkSequences,
    keys: RunKeys,
    sequence: u64,
    steps_per_env: Option<u32>,
    scan_dims: Option<(u32, u32)>,
    learner_incarnation: Option<u64>,
    /// Refusals and losses so far.
    pub counters: ReceiveCounters,
}

impl LearnerLink {
    /// Declares the learner's publishers, queryable and subscribers on `session`.
    ///
    /// # Errors
    /// [`LinkError::Zenoh`] when a declaration fails.
    pub fn new(session: Session, keys: RunKeys, run_id: u64) -> Result<Self, LinkError> {
        let weights_publisher = session
            .declare_publisher(keys.weights())
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(zenoh_error)?;
        let metrics_publisher = session
            .declare_publisher(keys.metrics())
            .wait()
            .map_err(zenoh_error)?;
        let control_publisher = session
            .declare_publisher(keys.control())
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(zenoh_error)?;
        let latest_weights: Arc<Mutex<Option<Vec<u8>>>> = Arc::default();
        let served = Arc::clone(&latest_weights);
        let weights_key = keys.weights();
        let weights_queryable = session
            .declare_queryable(keys.weights())
            .callback(move |query| {
                let latest = served
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .clone();
                if let Some(bytes) = latest {
                    if let Err(error) = query.reply(weights_key.clone(), bytes).wait() {
                        tracing::warn!(%error, "could not answer a weights query");
                    }
                }
            })
            .wait()
            .map_err(zenoh_error)?;
        let trajectories = session
            .declare_subscriber(keys.all_trajectories())
            .with(zenoh::handlers::FifoChannel::new(256))
            .wait()
            .map_err(zenoh_error)?;
        let liveliness = session
            .liveliness()
            .declare_subscriber(keys.all_workers_liveliness())
            .history(true)
            .wait()
            .map_err(zenoh_error)?;
        let weights_broadcaster = Broadcaster::start(weights_publisher, "weights")?;
        let control_broadcaster = Broadcaster::start(control_publisher, "control")?;
        Ok(Self {
            weights_broadcaster,
            control_broadcaster,
            session,
            run_id,
            metrics_publisher,
            latest_weights,
            _weights_queryable: weights_queryable,
            trajectories,
            liveliness,
            live_workers: BTreeSet::new(),
            sequences: ChunkSequences::default(),
            keys,
            sequence: 0,
            steps_per_env: None,
            scan_dims: None,
            learner_incarnation: None,
            counters: ReceiveCounters::default(),
        })
    }

    /// Refuses (and counts) chunks whose length is not `steps_per_env` from now on; without
    /// it any length is accepted.
    #[must_use]
    pub fn expecting_steps_per_env(mut self, steps_per_env: usize) -> Self {
        self.steps_per_env = u32::try_from(steps_per_env).ok();
        self
    }

    /// Refuses (and counts) chunks whose privileged-view values per half and step are not
    /// `(ground, space)` (the run's [`common::config::SimConfig::scan_dims`]) from now on, so
    /// that a worker on flat ground never feeds a crawl run's critic constant scans and a
    /// worker of another view never feeds its encoders another layout.
    #[must_use]
    pub fn expecting_scan_dims(mut self, (ground, space): (usize, usize)) -> Self {
        self.scan_dims = u32::try_from(ground).ok().zip(u32::try_from(space).ok());
        self
    }

    /// Refuses (and counts) chunks acted with the weights of another learner incarnation
    /// from now on ([`check_incarnation`]); without it the link takes any.
    pub fn expecting_learner_incarnation(mut self, incarnation: u64) -> Self {
        self.learner_incarnation = Some(incarnation);
        self
    }

    fn header(&mut self, policy_version: u64) -> Header {
        self.sequence += 1;
        Header {
            run_id: self.run_id,
            sender_id: 0,
            policy_version,
            sequence: self.sequence,
        }
    }

    /// Publishes policy weights of `policy_version` and makes them the queryable's answer at
    /// once. The put itself happens on the weights thread, so that a wedged peer never
    /// blocks training; newer weights replace ones not sent yet (a failed put is logged
    /// there: the next version, or the queryable, reaches the workers).
    pub fn publish_weights(&mut self, policy_version: u64, safetensors: Vec<u8>) {
        let header = self.header(policy_version);
        let bytes = wire::encode(&header, &Message::Weights(WeightsMessage { safetensors }));
        *self
            .latest_weights
            .lock()
            .unwrap_or_else(PoisonError::into_inner) = Some(bytes.clone());
        self.weights_broadcaster.send(bytes);
    }

    /// Publishes one iteration's metrics.
    ///
    /// # Errors
    /// [`LinkError::Zenoh`] when the put fails.
    pub fn publish_metrics(&mut self, metrics: MetricsMessage) -> Result<(), LinkError> {
        let header = self.header(0);
        let bytes = wire::encode(&header, &Message::Metrics(metrics));
        self.metrics_publisher
            .put(bytes)
            .wait()
            .map_err(zenoh_error)
    }

    /// Tells every worker to stop. The put happens on the control thread (as
    /// [`Self::publish_weights`]); dropping the link waits until it is sent.
    pub fn publish_stop(&mut self, reason: &str) {
        let header = self.header(0);
        let message = Message::Control(ControlMessage::Stop {
            reason: reason.to_owned(),
        });
        self.control_broadcaster
            .send(wire::encode(&header, &message));
    }

    /// Waits up to `timeout` for the next acceptable chunk, refusing (and counting) what is
    /// malformed, foreign, of another length or learner incarnation, a duplicate, or of a
    /// policy version outside `acceptable_versions`.
    pub fn receive_chunk(
        &mut self,
        timeout: Duration,
        acceptable_versions: RangeInclusive<u64>,
    ) -> Option<ReceivedChunk> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            let sample = match self.trajectories.recv_timeout(left) {
                Ok(Some(sample)) => sample,
                Ok(None) => return None,
                Err(error) => {
                    tracing::error!(%error, "trajectory subscriber closed");
                    return None;
                }
            };
            let key = sample.key_expr().as_str().to_owned();
            match self.check_chunk(&sample.payload().to_bytes(), &acceptable_versions) {
                Ok(chunk) => return Some(chunk),
                // Stale chunks are the expected cost of the lag bound (and of a resume, as are
                // a crashed learner's): counted, logged quietly; anything else is a defect
                // worth a warning.
                Err(refusal @ (Refusal::Stale { .. } | Refusal::PreviousLearner { .. })) => {
                    tracing::debug!(key, %refusal, "dropped a stale trajectory chunk");
                }
                // A second delivery comes with every chunk where two routes exist: counted
                // (`bus/duplicate`), not worth a warning each.
                Err(refusal @ Refusal::Duplicate { .. }) => {
                    tracing::debug!(key, %refusal, "dropped a duplicate trajectory chunk");
                }
                Err(refusal) => {
                    tracing::warn!(key, %refusal, "refused a trajectory message");
                }
            }
        }
    }

    /// Decodes and checks one trajectory message, counting the outcome.
    ///
    /// # Errors
    /// Why it was refused.
    pub fn check_chunk(
        &mut self,
        bytes: &[u8],
        acceptable_versions: &RangeInclusive<u64>,
    ) -> Result<ReceivedChunk, Refusal> {
        let (header, message) = match wire::decode(bytes) {
            Ok(decoded) => decoded,
            Err(error) => {
                self.counters.malformed += 1;
                return Err(Refusal::Wire(error));
            }
        };
        if let Err(error) = header.expect_run(self.run_id) {
            self.counters.foreign_run += 1;
            return Err(Refusal::Wire(error));
        }
        let chunk = match message {
            Message::Trajectory(chunk) => chunk,
            other => {
                self.counters.unexpected_kind += 1;
                return Err(Refusal::UnexpectedKind(other.kind_name()));
            }
        };
        if let Some(expected) = self.steps_per_env {
            if chunk.num_steps != expected {
                self.counters.wrong_length += 1;
                return Err(Refusal::WrongLength {
                    expected,
                    got: chunk.num_steps,
                });
            }
        }
        if let Some(expected) = self.scan_dims {
            let got = (chunk.ground_scan_dim, chunk.space_scan_dim);
            if got != expected {
                self.counters.wrong_length += 1;
                return Err(Refusal::WrongScans {
                    expected_ground: expected.0,
                    expected_space: expected.1,
                    got_ground: got.0,
                    got_space: got.1,
                });
            }
        }
        match self
            .sequences
            .note(header.sender_id, chunk.worker_incarnation, header.sequence)
        {
            Ok(SequenceNote::Newest { skipped }) => {
                self.counters.lost = self.counters.lost.saturating_add(skipped);
            }
            // Counted lost when the newer one came: it was only late.
            Ok(SequenceNote::Late) => self.counters.lost = self.counters.lost.saturating_sub(1),
            Err(refusal) => {
                self.counters.duplicate += 1;
                return Err(refusal);
            }
        }
        if let Err(refusal) = check_incarnation(chunk.learner_incarnation, self.learner_incarnation)
        {
            self.counters.previous_learner += 1;
            return Err(refusal);
        }
        if let Err(refusal) = check_version(header.policy_version, acceptable_versions) {
            self.counters.stale += 1;
            return Err(refusal);
        }
        self.counters.accepted += 1;
        *self
            .counters
            .accepted_by_worker
            .entry(header.sender_id)
            .or_default() += 1;
        Ok(ReceivedChunk {
            worker_id: header.sender_id,
            policy_version: header.policy_version,
            chunk: *chunk,
        })
    }

    /// Applies pending liveliness changes and returns the workers alive now.
    pub fn live_workers(&mut self) -> &BTreeSet<u32> {
        while let Ok(Some(sample)) = self.liveliness.try_recv() {
            let Some(worker_id) = self.keys.worker_id_from_key(sample.key_expr().as_str()) else {
                continue;
            };
            match sample.kind() {
                SampleKind::Put => {
                    if self.live_workers.insert(worker_id) {
                        tracing::info!(worker_id, "worker joined");
                    }
                }
                SampleKind::Delete => {
                    if self.live_workers.remove(&worker_id) {
                        tracing::warn!(worker_id, "worker left");
                    }
                }
            }
        }
        &self.live_workers
    }

    /// The session, for callers that declare more (tests, tools).
    pub fn session(&self) -> &Session {
        &self.session
    }
}

/// Why a trajectory message was refused.
#[derive(Debug, thiserror::Error)]
pub enum Refusal {
    /// Decoding or the run check failed.
    #[error(transparent)]
    Wire(#[from] WireError),
    /// Not a trajectory.
    #[error("a {0} message on a trajectory key")]
    UnexpectedKind(&'static str),
    /// A chunk of another length than the run's.
    #[error("a chunk of {got} steps per env where this run's ppo.steps_per_env is {expected}")]
    WrongLength {
        /// The run's `ppo.steps_per_env`.
        expected: u32,
        /// The chunk's.
        got: u32,
    },
    /// A chunk with another privileged-view shape than the run takes.
    #[error(
        "a chunk with {got_ground} + {got_space} privileged-view values per step (ground + \
         space) where this run takes {expected_ground} + {expected_space} (sim.terrain, \
         sim.scans or sim.privileged_view differ between worker and learner)"
    )]
    WrongScans {
        /// Ground-half values the run takes.
        expected_ground: u32,
        /// Space-half values the run takes.
        expected_space: u32,
        /// The chunk's ground half.
        got_ground: u32,
        /// The chunk's space half.
        got_space: u32,
    },
    /// A sequence number the same worker process already sent (`last` is the newest seen).
    #[error("worker {worker_id} sent sequence {sequence} again (newest seen {last})")]
    Duplicate {
        /// The sender.
        worker_id: u32,
        /// The chunk's sequence number.
        sequence: u64,
        /// The newest sequence number seen from that worker process.
        last: u64,
    },
    /// Acted with the weights of another learner incarnation: a learner that crashed after
    /// publishing them, whose version numbers this resumed one repeats with other weights.
    #[error("acted with the weights of learner incarnation {incarnation}, not this one's")]
    PreviousLearner {
        /// The chunk's incarnation.
        incarnation: u64,
    },
    /// Outside the accepted versions: beyond the policy-lag bound, or newer than the
    /// learner's own version.
    #[error("policy version {policy_version} is outside the accepted {oldest_acceptable}..={newest_acceptable}")]
    Stale {
        /// The chunk's version.
        policy_version: u64,
        /// The oldest version accepted (the lag bound).
        oldest_acceptable: u64,
        /// The newest: the learner's own version. A chunk beyond it was acted with weights a
        /// learner published after its last checkpoint and died; this learner, resumed from
        /// that checkpoint, never had them.
        newest_acceptable: u64,
    },
}

/// Whether a chunk acted with the weights of learner incarnation `chunk_incarnation` may
/// enter the batch of the learner `ours` (any, when `None`).
///
/// # Errors
/// [`Refusal::PreviousLearner`] for another incarnation.
pub fn check_incarnation(chunk_incarnation: u64, ours: Option<u64>) -> Result<(), Refusal> {
    match ours {
        Some(ours) if ours != chunk_incarnation => Err(Refusal::PreviousLearner {
            incarnation: chunk_incarnation,
        }),
        _ => Ok(()),
    }
}

/// Whether a chunk of `policy_version` may enter the batch.
///
/// # Errors
/// [`Refusal::Stale`] outside `acceptable`.
pub fn check_version(policy_version: u64, acceptable: &RangeInclusive<u64>) -> Result<(), Refusal> {
    if acceptable.contains(&policy_version) {
        Ok(())
    } else {
        Err(Refusal::Stale {
            policy_version,
            oldest_acceptable: *acceptable.start(),
            newest_acceptable: *acceptable.end(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_delivery_is_refused_and_a_gap_a_late_chunk_or_a_restart_is_not() {
        let newest = |skipped| Some(SequenceNote::Newest { skipped });
        let mut sequences = ChunkSequences::default();
        assert_eq!(sequences.note(1, 40, 1).ok(), newest(0));
        assert_eq!(sequences.note(1, 40, 2).ok(), newest(0));
        // Chunks 3 and 4 skipped; 4 arrives late (another route), 3 never.
        assert_eq!(sequences.note(1, 40, 5).ok(), newest(2));
        assert_eq!(sequences.note(1, 40, 4).ok(), Some(SequenceNote::Late));
        // A chunk that has arrived, again: a second delivery.
        for again in [5, 4, 2] {
            let refusal = sequences.note(1, 40, again).expect_err("a duplicate");
            assert!(
                matches!(
                    refusal,
                    Refusal::Duplicate {
                        worker_id: 1,
                        last: 5,
                        ..
                    }
                ),
                "{refusal}"
            );
        }
        // Beyond the window nothing can be told apart: refused.
        assert_eq!(
            sequences.note(1, 40, 5 + SEQUENCE_WINDOW).ok(),
            newest(SEQUENCE_WINDOW - 1)
        );
        assert!(sequences.note(1, 40, 3).is_err());
        // Another worker's sequence numbers are its own.
        assert_eq!(sequences.note(2, 41, 1).ok(), newest(0));
        // Worker 1 restarted (a new process): it counts from 1 again, nothing lost.
        assert_eq!(sequences.note(1, 42, 1).ok(), newest(0));
        assert_eq!(sequences.note(1, 42, 2).ok(), newest(0));
        assert!(sequences.note(1, 42, 2).is_err());
        // A worker that sends no incarnation cannot be told from its restart: never refused.
        assert_eq!(sequences.note(3, 0, 7).ok(), newest(0));
        assert_eq!(sequences.note(3, 0, 7).ok(), newest(0));
        assert_eq!(sequences.note(3, 0, 1).ok(), newest(0));
        assert_eq!(sequences.note(3, 0, 3).ok(), newest(1));
    }

    #[test]
    fn chunks_of_another_learner_incarnation_are_refused() {
        assert!(check_incarnation(7, Some(7)).is_ok());
        assert!(check_incarnation(7, None).is_ok());
        let refusal = check_incarnation(6, Some(7)).expect_err("a crashed learner's chunk");
        assert!(matches!(
            refusal,
            Refusal::PreviousLearner { incarnation: 6 }
        ));
        assert!(refusal.to_string().contains("incarnation 6"), "{refusal}");
        // A chunk acted with weights that carried no incarnation (0) is not ours either.
        assert!(check_incarnation(0, Some(7)).is_err());
    }

    #[test]
    fn versions_outside_the_lag_bound_or_ahead_of_the_learner_are_refused() {
        let acceptable = 5..=8;
        for version in [5, 6, 8] {
            assert!(check_version(version, &acceptable).is_ok(), "{version}");
        }
        // Too old for the lag bound.
        let old = check_version(4, &acceptable).expect_err("stale");
        assert!(
            old.to_string().contains("outside the accepted 5..=8"),
            "{old}"
        );
        // Newer than the learner: weights of a learner that died after its checkpoint.
        assert!(matches!(
            check_version(9, &acceptable),
            Err(Refusal::Stale {
                policy_version: 9,
                newest_acceptable: 8,
                ..
            })
        ));
    }
}
