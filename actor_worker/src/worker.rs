//! The rollout worker process: batched environments stepped with batched inference,
//! fixed-length trajectory chunks out, weights hot-swapped in between two steps.
//!
//! A worker never fails on what it receives: bad weights are refused and counted, and the
//! policy it has keeps running; it keeps working across a learner restart (it re-queries the
//! weights when none arrive for a while) and stops cleanly on the learner's stop message or
//! Ctrl-C.

use crate::env::{BatchedEnv, EpisodeEnd, EpisodeSummary, RewardTerm};
use crate::link::{ReceivedWeights, WorkerLink};
use crate::sim::RobotDescription;
use anyhow::Context;
use common::config::{RewardConfig, RunConfig};
use common::keys::RunKeys;
use common::layout::{COMMAND_DIM, HISTORY_DIM, NUM_JOINTS, PRIVILEGED_DIM, PROPRIO_DIM};
use common::nn::{curriculum_in_weights, PolicyNetworks, PolicyWorkspace};
use common::wire::{CurriculumLevels, EpisodeStatistics, TrajectoryChunk};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// What a worker is started with.
#[derive(Debug, Clone)]
pub struct WorkerOptions {
    /// The run configuration (the learner's: same run name, network and sim sections).
    pub config: RunConfig,
    /// Unique id of this worker in the run.
    pub worker_id: u32,
    /// Endpoints to connect to besides `bus.connect`.
    pub connect: Vec<String>,
    /// Exit after this many chunks (tests, smoke runs); `None` runs until stopped.
    pub max_chunks: Option<u64>,
    /// Stop when the process that started this one exits (`train --local` workers: a learner
    /// killed without its Ctrl-C handler must not leave them collecting for nobody).
    pub exit_with_parent: bool,
}

/// Whether the process that started this one has gone (the worker was re-parented).
#[derive(Debug, Clone, Copy)]
struct ParentWatch {
    parent_at_start: Option<u32>,
}

impl ParentWatch {
    fn new(enabled: bool) -> Self {
        Self {
            parent_at_start: enabled.then(parent_process_id).flatten(),
        }
    }

    fn parent_gone(&self) -> bool {
        self.parent_at_start
            .is_some_and(|parent| parent_process_id() != Some(parent))
    }
}

#[cfg(unix)]
fn parent_process_id() -> Option<u32> {
    Some(std::os::unix::process::parent_id())
}

#[cfg(not(unix))]
fn parent_process_id() -> Option<u32> {
    None
}

/// The stop reason when the starting process has gone.
const PARENT_GONE: &str = "the process that started this worker has exited";

/// Why the worker must stop now, if it must: the learner's stop message, Ctrl-C or SIGTERM
/// (`interrupted`), or the starting process gone. Cheap enough to ask between two env steps,
/// so a stop is obeyed within one step rather than one chunk (seconds with 256 crawl envs,
/// longer than the grace `train --local` gives its workers).
fn stop_reason(
    link: &mut WorkerLink,
    interrupted: &AtomicBool,
    parent: &ParentWatch,
) -> Option<String> {
    if let Some(reason) = link.stop_requested() {
        return Some(reason);
    }
    if interrupted.load(Ordering::SeqCst) {
        return Some("interrupted".to_owned());
    }
    parent.parent_gone().then(|| PARENT_GONE.to_owned())
}

/// What a worker did, reported when it stops.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WorkerSummary {
    /// Chunks published.
    pub chunks: u64,
    /// Environment steps simulated.
    pub env_steps: u64,
    /// Weight versions swapped in.
    pub weight_swaps: u64,
    /// Messages refused.
    pub refused: u64,
    /// Why it stopped.
    pub stop_reason: String,
}

/// A worker id from the host name and the process id, for workers started by hand.
pub fn default_worker_id() -> u32 {
    let host = std::fs::read_to_string("/etc/hostname").unwrap_or_default();
    let mut hash = crc32fast::Hasher::new();
    hash.update(host.trim().as_bytes());
    hash.update(&std::process::id().to_le_bytes());
    hash.finalize() & 0x7fff_ffff
}

/// The policy a worker acts with, and the version it came as.
struct ActingPolicy {
    version: u64,
    learner_incarnation: u64,
    networks: PolicyNetworks,
}

impl ActingPolicy {
    /// Whether `weights` are other than the ones acting: another version, or the same
    /// version from another learner incarnation (a resumed learner repeats versions).
    fn differs_from(&self, weights: &ReceivedWeights) -> bool {
        (weights.learner_incarnation, weights.policy_version)
            != (self.learner_incarnation, self.version)
    }
}

fn load_policy(weights: &ReceivedWeights, config: &RunConfig) -> anyhow::Result<ActingPolicy> {
    let networks = PolicyNetworks::from_safetensors(&weights.safetensors)?;
    networks.ensure_layout(&config.network)?;
    Ok(ActingPolicy {
        version: weights.policy_version,
        learner_incarnation: weights.learner_incarnation,
        networks,
    })
}

/// Makes `policy` the one the environments' rewards are computed for: its version sets the
/// regularization curriculum's scale ([`common::curriculum::regularization_scale`]).
fn act_with(env: &mut BatchedEnv, reward: &RewardConfig, policy: ActingPolicy) -> ActingPolicy {
    env.set_regularization_scale(common::curriculum::regularization_scale(
        reward,
        policy.version,
    ));
    policy
}

/// Starts a fresh batch at the run's curriculum levels, which the learner's weights carry
/// ([`curriculum_in_weights`]): a worker joining a resumed run, or one restarted after a
/// crash, trains where the run is rather than at level 0. A curriculum that does not fit
/// this run is logged and ignored (the batch keeps its initial levels).
fn start_at_run_levels(env: &mut BatchedEnv, weights: &ReceivedWeights) {
    let levels = match curriculum_in_weights(&weights.safetensors) {
        Ok(Some(levels)) if !levels.is_empty() => levels,
        Ok(_) => return,
        Err(error) => {
            tracing::warn!(%error, "the weights' curriculum is unreadable; starting at the initial levels");
            return;
        }
    };
    match env.start_at_levels(&levels) {
        Ok(moved) => tracing::info!(
            moved,
            mean_level = levels.mean_level(None).unwrap_or(0.0),
            "environments start at the run's curriculum levels"
        ),
        Err(error) => {
            tracing::warn!(%error, "the run's curriculum does not fit; starting at the initial levels")
        }
    }
}

/// How long a worker waits for weights before asking again.
const WEIGHTS_QUERY_INTERVAL: Duration = Duration::from_secs(2);

/// Runs a worker until stopped.
///
/// # Errors
/// When the robot description or the environments cannot be built, or the bus cannot be
/// opened. Bad messages are counted, not errors.
pub fn run(options: WorkerOptions) -> anyhow::Result<WorkerSummary> {
    let WorkerOptions {
        config,
        worker_id,
        connect,
        max_chunks,
        exit_with_parent,
    } = options;
    let parent = ParentWatch::new(exit_with_parent);
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    // A second handler (tests run several workers in one process) is not an error.
    let _ = ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst));

    let robot = RobotDescription::from_config(&config.sim)?;
    let num_envs = config.bus.envs_per_worker;
    let seed = config.run.seed ^ (u64::from(worker_id) << 32);
    let mut env = BatchedEnv::new(num_envs, &config.sim, &config.reward, &robot, seed)
        .context("building the environments")?;
    let session = common::bus::open_session(&config.bus, &connect)?;
    let mut link = WorkerLink::new(session, RunKeys::new(&config.run.name), worker_id)?;
    tracing::info!(worker_id, num_envs, run = %config.run.name, "worker up, waiting for weights");

    let mut summary = WorkerSummary::default();
    let policy = loop {
        if let Some(reason) = stop_reason(&mut link, &stop, &parent) {
            summary.stop_reason = format!("{reason} (before any weights arrived)");
            return Ok(summary);
        }
        let received = link
            .newest_published_weights()
            .or_else(|| link.fetch_latest_weights(WEIGHTS_QUERY_INTERVAL));
        if let Some(weights) = received {
            match load_policy(&weights, &config) {
                Ok(policy) => {
                    start_at_run_levels(&mut env, &weights);
                    // Episode ends spread over one length from the start, as in a long run.
                    env.stagger_episode_ends();
                    break policy;
                }
                Err(error) => tracing::error!(%error, "refused weights"),
            }
        }
    };
    tracing::info!(worker_id, version = policy.version, "acting");
    let mut policy = act_with(&mut env, &config.reward, policy);

    let steps = config.ppo.steps_per_env;
    // The chunks carry the config's privileged view at its own size per half, which the
    // learner checks against the same config; the environments must write exactly that.
    let scan_dims = config.sim.scan_dims();
    if env.scan_dims() != scan_dims {
        let (ground, space) = env.scan_dims();
        anyhow::bail!(
            "the environments write {ground} + {space} privileged-view values per step, but \
             sim.privileged_view = {:?} gives {} + {}",
            config.sim.privileged_view,
            scan_dims.0,
            scan_dims.1
        );
    }
    let mut recorder = ChunkRecorder::new(num_envs, steps, scan_dims);
    let mut workspace = PolicyWorkspace::new(&policy.networks, num_envs);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let mut actions = vec![0.0f32; num_envs * NUM_JOINTS];
    let mut log_probs = vec![0.0f32; num_envs];
    let mut last_weights_at = Instant::now();
    'chunks: loop {
        let mut chunk_version = policy.version;
        // The chunk is tagged with the weights it started with (the oldest in it).
        recorder.chunk.learner_incarnation = policy.learner_incarnation;
        for step in 0..steps {
            // A stop mid-chunk drops the partial chunk: the learner that asked wants no more
            // data, and an interrupted or orphaned worker has no one to send it to.
            if let Some(reason) = stop_reason(&mut link, &stop, &parent) {
                if step > 0 {
                    tracing::info!(
                        step,
                        steps,
                        "stopped mid-chunk; its partial chunk is dropped"
                    );
                }
                summary.stop_reason = reason;
                break 'chunks;
            }
            // Hot-swap between two steps: the new networks are fully built before the swap.
            if let Some(weights) = link.newest_published_weights() {
                last_weights_at = Instant::now();
                if policy.differs_from(&weights) {
                    match load_policy(&weights, &config) {
                        Ok(new_policy) => {
                            policy = act_with(&mut env, &config.reward, new_policy);
                            summary.weight_swaps += 1;
                        }
                        Err(error) => tracing::error!(%error, "refused weights"),
                    }
                }
            }
            chunk_version = chunk_version.min(policy.version);
            let observation = env.output();
            recorder.record_frame(step, &observation);
            let output = policy.networks.forward(
                observation.history,
                observation.proprio,
                observation.command,
                num_envs,
                &mut workspace,
            );
            policy.networks.sample_actions(
                output.action_mean,
                observation.command,
                &mut rng,
                &mut actions,
                &mut log_probs,
            );
            recorder.record_action(step, output.action_mean, &actions, &log_probs);
            let result = env.step(&actions).context("stepping the environments")?;
            recorder.record_outcome(step, &result);
        }
        recorder.record_frame(steps, &env.output());
        recorder.finish(
            policy.networks.log_std(),
            &env.take_episode_summary(),
            env.curriculum_levels(),
        );
        let bytes = link.publish_chunk(chunk_version, &mut recorder.chunk)?;
        summary.chunks += 1;
        summary.env_steps += (steps * num_envs) as u64;
        tracing::debug!(
            chunk = summary.chunks,
            bytes,
            version = chunk_version,
            "chunk published"
        );

        if max_chunks.is_some_and(|max| summary.chunks >= max) {
            summary.stop_reason = "chunk limit reached".to_owned();
            break;
        }
        // A learner that restarted publishes nothing new until its first update: ask again.
        if last_weights_at.elapsed() > WEIGHTS_QUERY_INTERVAL * 5 {
            if let Some(weights) = link.fetch_latest_weights(WEIGHTS_QUERY_INTERVAL) {
                last_weights_at = Instant::now();
                if policy.differs_from(&weights) {
                    if let Ok(new_policy) = load_policy(&weights, &config) {
                        policy = act_with(&mut env, &config.reward, new_policy);
                        summary.weight_swaps += 1;
                    }
                }
            }
        }
    }
    summary.refused = link.refused;
    Ok(summary)
}

/// Fills one [`TrajectoryChunk`] step by step; its buffers are allocated once.
struct ChunkRecorder {
    num_envs: usize,
    chunk: TrajectoryChunk,
}

impl ChunkRecorder {
    fn new(num_envs: usize, steps: usize, (ground_dim, space_dim): (usize, usize)) -> Self {
        let frames = (steps + 1) * num_envs;
        let transitions = steps * num_envs;
        Self {
            num_envs,
            chunk: TrajectoryChunk {
                num_envs: num_envs as u32,
                num_steps: steps as u32,
                ground_scan_dim: ground_dim as u32,
                space_scan_dim: space_dim as u32,
                history: vec![0.0; frames * HISTORY_DIM],
                command: vec![0.0; frames * COMMAND_DIM],
                privileged: vec![0.0; frames * PRIVILEGED_DIM],
                ground_scan: vec![0.0; frames * ground_dim],
                space_scan: vec![0.0; frames * space_dim],
                next_proprio: vec![0.0; transitions * PROPRIO_DIM],
                actions: vec![0.0; transitions * NUM_JOINTS],
                action_mean: vec![0.0; transitions * NUM_JOINTS],
                action_std: vec![1.0; NUM_JOINTS],
                log_prob: vec![0.0; transitions],
                rewards: vec![0.0; transitions],
                dones: vec![0; transitions],
                timeouts: vec![0; transitions],
                episodes: EpisodeStatistics::default(),
                curriculum: CurriculumLevels::default(),
                learner_incarnation: 0,
                worker_incarnation: 0,
            },
        }
    }

    fn record_frame(&mut self, frame: usize, observation: &crate::env::StepOutput<'_>) {
        let n = self.num_envs;
        let chunk = &mut self.chunk;
        chunk.history[frame * n * HISTORY_DIM..][..n * HISTORY_DIM]
            .copy_from_slice(observation.history);
        chunk.command[frame * n * COMMAND_DIM..][..n * COMMAND_DIM]
            .copy_from_slice(observation.command);
        chunk.privileged[frame * n * PRIVILEGED_DIM..][..n * PRIVILEGED_DIM]
            .copy_from_slice(observation.privileged);
        let (ground, space) = (
            chunk.ground_scan_dim as usize,
            chunk.space_scan_dim as usize,
        );
        chunk.ground_scan[frame * n * ground..][..n * ground]
            .copy_from_slice(observation.ground_scan);
        chunk.space_scan[frame * n * space..][..n * space].copy_from_slice(observation.space_scan);
    }

    fn record_action(&mut self, step: usize, mean: &[f32], actions: &[f32], log_probs: &[f32]) {
        let n = self.num_envs;
        let chunk = &mut self.chunk;
        chunk.action_mean[step * n * NUM_JOINTS..][..n * NUM_JOINTS].copy_from_slice(mean);
        chunk.actions[step * n * NUM_JOINTS..][..n * NUM_JOINTS].copy_from_slice(actions);
        chunk.log_prob[step * n..][..n].copy_from_slice(log_probs);
    }

    fn record_outcome(&mut self, step: usize, outcome: &crate::env::StepOutput<'_>) {
        let n = self.num_envs;
        let chunk = &mut self.chunk;
        chunk.next_proprio[step * n * PROPRIO_DIM..][..n * PROPRIO_DIM]
            .copy_from_slice(outcome.next_proprio);
        chunk.rewards[step * n..][..n].copy_from_slice(outcome.rewards);
        for (flag, &done) in chunk.dones[step * n..][..n].iter_mut().zip(outcome.dones) {
            *flag = u8::from(done);
        }
        for (flag, &timeout) in chunk.timeouts[step * n..][..n]
            .iter_mut()
            .zip(outcome.timeouts)
        {
            *flag = u8::from(timeout);
        }
    }

    fn finish(&mut self, log_std: &[f32], episodes: &EpisodeSummary, curriculum: CurriculumLevels) {
        for (std, &log_std) in self.chunk.action_std.iter_mut().zip(log_std) {
            *std = log_std.exp();
        }
        self.chunk.episodes = episode_statistics(episodes);
        self.chunk.curriculum = curriculum;
    }
}

/// The wire form of the environment's episode summary.
fn episode_statistics(summary: &EpisodeSummary) -> EpisodeStatistics {
    EpisodeStatistics {
        episodes: summary.episodes,
        timeouts: summary.ended_by(EpisodeEnd::TimeOut),
        length_steps_sum: summary.length_steps_sum,
        return_sum: summary.return_sum,
        tracking_lin_vel_sum: summary.tracking_lin_vel_sum,
        reward_term_rate_sums: RewardTerm::ALL
            .iter()
            .zip(summary.term_rate_sums)
            .map(|(term, sum)| (term.name().to_owned(), sum))
            .collect(),
        end_counts: EpisodeEnd::ALL
            .iter()
            .map(|&end| (episode_end_name(end).to_owned(), summary.ended_by(end)))
            .collect(),
        terrain_levels: summary.terrain_level_counts().collect(),
        course_verdicts: summary.course_verdict_counts().collect(),
        course_walked_m_sums: summary.course_walked_m_sums_by_name().collect(),
    }
}

/// The metric name of a way of ending.
fn episode_end_name(end: EpisodeEnd) -> &'static str {
    match end {
        EpisodeEnd::Tilt => "tilt",
        EpisodeEnd::TrunkContact => "trunk_contact",
        EpisodeEnd::BaseTooLow => "base_too_low",
        EpisodeEnd::Diverged => "diverged",
        EpisodeEnd::TimeOut => "time_out",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::NetworkConfig;
    use common::nn::PplNetworks;

    #[test]
    fn weights_differ_by_version_or_by_learner_incarnation() {
        let networks = PplNetworks::<f32>::new(
            &NetworkConfig::default(),
            1.0,
            &mut ChaCha8Rng::seed_from_u64(2),
        )
        .to_policy_networks(None);
        let acting = ActingPolicy {
            version: 7,
            learner_incarnation: 11,
            networks,
        };
        let weights = |policy_version, learner_incarnation| ReceivedWeights {
            run_id: 1,
            policy_version,
            learner_incarnation,
            safetensors: Vec::new(),
        };
        assert!(!acting.differs_from(&weights(7, 11)));
        assert!(acting.differs_from(&weights(8, 11)));
        // A resumed learner's version 7 is not the crashed one's.
        assert!(acting.differs_from(&weights(7, 12)));
    }
}
