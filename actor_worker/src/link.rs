//! The worker's side of the bus: weights and run control in, trajectory chunks out, a
//! liveliness token held while the worker lives (SPEC §6).

use common::bus::{zenoh_error, LinkError};
use common::keys::RunKeys;
use common::nn::incarnation_in_weights;
use common::wire::{self, ControlMessage, Header, Message, TrajectoryChunk};
use std::time::Duration;
use zenoh::handlers::FifoChannelHandler;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

/// Weights received from the learner.
#[derive(Debug, Clone)]
pub struct ReceivedWeights {
    /// The learner's run id (a worker binds to the run of the first weights it gets).
    pub run_id: u64,
    /// Version of these weights.
    pub policy_version: u64,
    /// The incarnation of the learner that published them (0 when they carry none): with
    /// the version, what tells two weights apart, since a resumed learner repeats versions.
    pub learner_incarnation: u64,
    /// The safetensors bytes.
    pub safetensors: Vec<u8>,
}

/// The worker's Zenoh entities.
pub struct WorkerLink {
    worker_id: u32,
    keys: RunKeys,
    session: Session,
    trajectory_publisher: Publisher<'static>,
    weights: Subscriber<FifoChannelHandler<Sample>>,
    control: Subscriber<FifoChannelHandler<Sample>>,
    _token: LivelinessToken,
    run_id: Option<u64>,
    sequence: u64,
    worker_incarnation: u64,
    /// Messages refused (malformed or foreign) on the weights and control keys.
    pub refused: u64,
}

impl WorkerLink {
    /// Declares the worker's entities; the liveliness token tells the learner it has joined.
    ///
    /// # Errors
    /// [`LinkError::Zenoh`] when a declaration fails.
    pub fn new(session: Session, keys: RunKeys, worker_id: u32) -> Result<Self, LinkError> {
        // Trajectories must not be dropped under congestion: block instead (Zenoh's default
        // for puts is to drop), and let sequence numbers reveal any loss that remains.
        let trajectory_publisher = session
            .declare_publisher(keys.trajectory(worker_id))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(zenoh_error)?;
        let weights = session
            .declare_subscriber(keys.weights())
            .wait()
            .map_err(zenoh_error)?;
        let control = session
            .declare_subscriber(keys.control())
            .wait()
            .map_err(zenoh_error)?;
        let token = session
            .liveliness()
            .declare_token(keys.worker_liveliness(worker_id))
            .wait()
            .map_err(zenoh_error)?;
        Ok(Self {
            worker_id,
            keys,
            session,
            trajectory_publisher,
            weights,
            control,
            _token: token,
            run_id: None,
            sequence: 0,
            worker_incarnation: rand::random::<u64>().max(1),
            refused: 0,
        })
    }

    /// This worker's id.
    pub fn worker_id(&self) -> u32 {
        self.worker_id
    }

    fn accept_weights(&mut self, bytes: &[u8]) -> Option<ReceivedWeights> {
        match wire::decode(bytes) {
            Ok((header, Message::Weights(weights))) => {
                if let Some(run_id) = self.run_id {
                    if let Err(error) = header.expect_run(run_id) {
                        // A worker serves the run of the first weights it got: a forged or
                        // stray weights message must not redirect it (a resumed learner
                        // keeps its run id; a fresh run gets fresh workers).
                        self.refused += 1;
                        tracing::warn!(
                            %error,
                            "refused weights of another run (restart the worker to join a new run)"
                        );
                        return None;
                    }
                }
                let learner_incarnation = match incarnation_in_weights(&weights.safetensors) {
                    Ok(incarnation) => incarnation,
                    Err(error) => {
                        self.refused += 1;
                        tracing::warn!(%error, "refused weights with unreadable metadata");
                        return None;
                    }
                };
                self.run_id = Some(header.run_id);
                Some(ReceivedWeights {
                    run_id: header.run_id,
                    policy_version: header.policy_version,
                    learner_incarnation,
                    safetensors: weights.safetensors,
                })
            }
            Ok((_, other)) => {
                self.refused += 1;
                tracing::warn!(
                    kind = other.kind_name(),
                    "refused a non-weights message on the weights key"
                );
                None
            }
            Err(error) => {
                self.refused += 1;
                tracing::warn!(%error, "refused malformed weights");
                None
            }
        }
    }

    /// Asks the learner's queryable for the latest weights, waiting up to `timeout`.
    pub fn fetch_latest_weights(&mut self, timeout: Duration) -> Option<ReceivedWeights> {
        let replies = match self
            .session
            .get(self.keys.weights())
            .timeout(timeout)
            .wait()
        {
            Ok(replies) => replies,
            Err(error) => {
                tracing::warn!(%error, "weights query failed");
                return None;
            }
        };
        let mut newest: Option<ReceivedWeights> = None;
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                if let Some(weights) = self.accept_weights(&sample.payload().to_bytes()) {
                    if newest
                        .as_ref()
                        .is_none_or(|n| weights.policy_version > n.policy_version)
                    {
                        newest = Some(weights);
                    }
                }
            }
        }
        newest
    }

    /// The newest weights published since the last call, if any (older ones are skipped).
    pub fn newest_published_weights(&mut self) -> Option<ReceivedWeights> {
        let mut newest: Option<ReceivedWeights> = None;
        while let Ok(Some(sample)) = self.weights.try_recv() {
            if let Some(weights) = self.accept_weights(&sample.payload().to_bytes()) {
                newest = Some(weights);
            }
        }
        newest
    }

    /// Waits up to `timeout` for published weights; returns the newest that arrived (the
    /// transport bench times weights latency with it).
    pub fn wait_published_weights(&mut self, timeout: Duration) -> Option<ReceivedWeights> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            let sample = match self.weights.recv_timeout(left) {
                Ok(Some(sample)) => sample,
                Ok(None) | Err(_) => return None,
            };
            if let Some(weights) = self.accept_weights(&sample.payload().to_bytes()) {
                return Some(self.newest_published_weights().unwrap_or(weights));
            }
        }
    }

    /// Whether the learner asked the workers to stop (with its reason).
    pub fn stop_requested(&mut self) -> Option<String> {
        while let Ok(Some(sample)) = self.control.try_recv() {
            match wire::decode(&sample.payload().to_bytes()) {
                Ok((header, Message::Control(ControlMessage::Stop { reason }))) => {
                    if self.run_id.is_none_or(|run_id| run_id == header.run_id) {
                        return Some(reason);
                    }
                    self.refused += 1;
                }
                Ok(_) | Err(_) => {
                    self.refused += 1;
                    tracing::warn!("refused a malformed control message");
                }
            }
        }
        None
    }

    /// Publishes one chunk produced with `policy_version` (blocking under congestion),
    /// stamped with this process's incarnation (drawn when the link is made, never 0), so
    /// that the learner tells a restarted worker, whose sequence numbers start again at 1,
    /// from a duplicate delivery.
    ///
    /// # Errors
    /// [`LinkError::Zenoh`] when the put fails, or when no weights (hence no run id) have
    /// been received yet.
    pub fn publish_chunk(
        &mut self,
        policy_version: u64,
        chunk: &mut TrajectoryChunk,
    ) -> Result<usize, LinkError> {
        let run_id = self.run_id.ok_or_else(|| {
            LinkError::Zenoh("no weights received yet: run id unknown".to_owned())
        })?;
        self.sequence += 1;
        chunk.worker_incarnation = self.worker_incarnation;
        let header = Header {
            run_id,
            sender_id: self.worker_id,
            policy_version,
            sequence: self.sequence,
        };
        let bytes = wire::encode_trajectory(&header, chunk);
        let len = bytes.len();
        self.trajectory_publisher
            .put(bytes)
            .wait()
            .map_err(zenoh_error)?;
        Ok(len)
    }
}
