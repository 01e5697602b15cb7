//! `learner bench --transport`: the bus with the real messages and the real links (issue 5
//! §8). One learner session and two worker sessions in peer mode over loopback TCP, as
//! `train --local` connects its worker processes:
//!
//! - **trajectory throughput**: both workers publish full-size chunks (256 environments ×
//!   24 steps, with and without the 2 × 720-ray scans) through [`WorkerLink::publish_chunk`]
//!   (congestion control `Block`) as fast as they can; the learner takes them with
//!   [`LearnerLink::receive_chunk`] (decode, checksum, shape and finiteness checks) and counts
//!   bytes;
//! - **weights latency**: the learner publishes full-size weights (the default network
//!   layout) with [`LearnerLink::publish_weights`]; each worker thread waits on its
//!   subscriber and records when each version arrives, on the process's one clock.

use crate::link::LearnerLink;
use actor_worker::link::WorkerLink;
use anyhow::Context;
use common::bus::open_session;
use common::config::{BusConfig, NetworkConfig};
use common::keys::RunKeys;
use common::layout::{
    COMMAND_DIM, HISTORY_DIM, NUM_JOINTS, PRIVILEGED_DIM, PROPRIO_DIM, SCAN_HALF_DIM,
};
use common::nn::PplNetworks;
use common::wire::TrajectoryChunk;
use rand::SeedableRng;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Barrier};
use std::time::{Duration, Instant};

/// Workers in the bench, as in the default local mode.
const WORKERS: u32 = 2;
/// Environments per worker and steps per chunk, as in the default config.
const CHUNK_ENVS: usize = 256;
const CHUNK_STEPS: usize = 24;
/// Weights publications timed.
const WEIGHTS_ROUNDS: u64 = 50;

/// A full-size chunk with plausible values (every check of the learner passes).
pub fn full_size_chunk(num_envs: usize, num_steps: usize, with_scans: bool) -> TrajectoryChunk {
    let frames = (num_steps + 1) * num_envs;
    let steps = num_steps * num_envs;
    let scan_dim = if with_scans { SCAN_HALF_DIM } else { 0 };
    let ramp = |len: usize, scale: f32| -> Vec<f32> {
        (0..len)
            .map(|i| scale * ((i % 97) as f32 / 97.0 - 0.5))
            .collect()
    };
    TrajectoryChunk {
        num_envs: num_envs as u32,
        num_steps: num_steps as u32,
        ground_scan_dim: scan_dim as u32,
        space_scan_dim: scan_dim as u32,
        history: ramp(frames * HISTORY_DIM, 2.0),
        command: ramp(frames * COMMAND_DIM, 1.0),
        privileged: ramp(frames * PRIVILEGED_DIM, 1.0),
        ground_scan: vec![0.4; frames * scan_dim],
        space_scan: vec![0.6; frames * scan_dim],
        next_proprio: ramp(steps * PROPRIO_DIM, 2.0),
        actions: ramp(steps * NUM_JOINTS, 1.0),
        action_mean: ramp(steps * NUM_JOINTS, 1.0),
        action_std: vec![0.5; NUM_JOINTS],
        log_prob: vec![-8.0; steps],
        rewards: vec![0.01; steps],
        dones: vec![0; steps],
        timeouts: vec![0; steps],
        episodes: Default::default(),
        curriculum: Default::default(),
        learner_incarnation: 0,
        worker_incarnation: 0,
    }
}

/// Bytes of `chunk` on the wire (envelope included).
fn message_len(chunk: &TrajectoryChunk) -> usize {
    let header = common::wire::Header {
        run_id: 0,
        sender_id: 0,
        policy_version: 0,
        sequence: 0,
    };
    common::wire::encode_trajectory(&header, chunk).len()
}

/// Percentiles (nearest rank) of `values`, as (p50, p99, max).
fn percentiles(values: &mut [f64]) -> (f64, f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    values.sort_by(f64::total_cmp);
    let rank =
        |q: f64| values[((q * values.len() as f64).ceil() as usize).clamp(1, values.len()) - 1];
    (rank(0.5), rank(0.99), values[values.len() - 1])
}

/// The learner's and the workers' links, connected.
struct Links {
    learner: LearnerLink,
    workers: Vec<WorkerLink>,
}

fn connect(run_name: &str) -> anyhow::Result<Links> {
    let port = common::bus::free_loopback_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let keys = RunKeys::new(run_name);
    let learner_session = open_session(&BusConfig::peer(vec![endpoint.clone()], Vec::new()), &[])?;
    let learner = LearnerLink::new(
        learner_session,
        keys.clone(),
        0xBE7C_0000 + u64::from(std::process::id()),
    )?;
    let mut workers = Vec::new();
    for worker_id in 1..=WORKERS {
        let session = open_session(
            &BusConfig::peer(vec!["tcp/127.0.0.1:0".to_owned()], vec![endpoint.clone()]),
            &[],
        )?;
        workers.push(WorkerLink::new(session, keys.clone(), worker_id)?);
    }
    Ok(Links { learner, workers })
}

/// Runs the bench for about `seconds` per chunk kind; returns the figures as one JSON object.
///
/// # Errors
/// When a session cannot open, or the workers never see the learner's weights.
pub fn run_transport_bench(seconds: f64) -> anyhow::Result<serde_json::Value> {
    let Links {
        mut learner,
        workers,
    } = connect(&format!("bench-transport-{}", std::process::id()))?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let weights = PplNetworks::<f32>::new(&NetworkConfig::default(), 1.0, &mut rng)
        .to_policy_networks(None)
        .to_safetensors()
        .context("serialising the bench weights")?;
    let weights_bytes = weights.len();
    learner.publish_weights(0, weights.clone());
    // Every worker learns the run id from the queryable, as a late joiner does.
    let mut workers = workers;
    for worker in &mut workers {
        let deadline = Instant::now() + Duration::from_secs(10);
        while worker
            .fetch_latest_weights(Duration::from_millis(500))
            .is_none()
        {
            anyhow::ensure!(
                Instant::now() < deadline,
                "worker {} never saw the learner",
                worker.worker_id()
            );
        }
    }
    let mut figures = serde_json::Map::new();
    figures.insert("weights_bytes".into(), weights_bytes.into());

    // Weights latency: publish, each worker waits on its subscriber.
    let clock = Instant::now();
    let start = Arc::new(Barrier::new(workers.len() + 1));
    let mut handles = Vec::new();
    for mut worker in workers {
        let start = Arc::clone(&start);
        handles.push(std::thread::spawn(move || {
            start.wait();
            let mut arrivals = Vec::new();
            // Version 0 (the set-up publication) may still be queued: skip it; stop at the
            // last version or when nothing comes for 5 s.
            while let Some(received) = worker.wait_published_weights(Duration::from_secs(5)) {
                if received.policy_version == 0 {
                    continue;
                }
                arrivals.push((received.policy_version, clock.elapsed()));
                if received.policy_version >= WEIGHTS_ROUNDS {
                    break;
                }
            }
            (worker, arrivals)
        }));
    }
    start.wait();
    std::thread::sleep(Duration::from_millis(100));
    let mut sent = Vec::new();
    for version in 1..=WEIGHTS_ROUNDS {
        sent.push(clock.elapsed());
        learner.publish_weights(version, weights.clone());
        // One version at a time, as in training (an update takes seconds).
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut workers = Vec::new();
    for handle in handles {
        let (worker, arrivals) = handle
            .join()
            .map_err(|_| anyhow::anyhow!("a worker thread panicked"))?;
        let mut latencies_us: Vec<f64> = arrivals
            .iter()
            .filter(|(version, _)| (1..=WEIGHTS_ROUNDS).contains(version))
            .map(|&(version, at)| {
                let published = sent[(version - 1) as usize];
                at.saturating_sub(published).as_secs_f64() * 1e6
            })
            .collect();
        let received = latencies_us.len();
        let (p50, p99, max) = percentiles(&mut latencies_us);
        let id = worker.worker_id();
        figures.insert(format!("weights_latency_us_p50_worker{id}"), p50.into());
        figures.insert(format!("weights_latency_us_p99_worker{id}"), p99.into());
        figures.insert(format!("weights_latency_us_max_worker{id}"), max.into());
        figures.insert(format!("weights_received_worker{id}"), received.into());
        workers.push(worker);
    }
    figures.insert("weights_published".into(), WEIGHTS_ROUNDS.into());

    // Trajectory throughput, without and with scans.
    for (name, with_scans) in [("flat", false), ("scans", true)] {
        let chunk = Arc::new(full_size_chunk(CHUNK_ENVS, CHUNK_STEPS, with_scans));
        let stop = Arc::new(AtomicBool::new(false));
        let mut handles = Vec::new();
        for mut worker in workers.drain(..) {
            let chunk = Arc::clone(&chunk);
            let stop = Arc::clone(&stop);
            handles.push(std::thread::spawn(move || {
                // Each worker stamps its own copy with its incarnation.
                let mut chunk = TrajectoryChunk::clone(&chunk);
                let mut published = 0u64;
                let mut error = None;
                while !stop.load(Ordering::Relaxed) {
                    match worker.publish_chunk(WEIGHTS_ROUNDS, &mut chunk) {
                        Ok(_) => published += 1,
                        Err(e) => {
                            error = Some(e);
                            break;
                        }
                    }
                }
                (worker, published, error)
            }));
        }
        let began = Instant::now();
        let mut received = 0u64;
        let mut first: Option<Instant> = None;
        while began.elapsed().as_secs_f64() < seconds {
            if let Some(got) = learner.receive_chunk(Duration::from_millis(500), 0..=u64::MAX) {
                first.get_or_insert_with(Instant::now);
                received += 1;
                std::hint::black_box(&got);
            }
        }
        let elapsed_s = first.map_or(0.0, |f| f.elapsed().as_secs_f64());
        stop.store(true, Ordering::Relaxed);
        // Drain what is in flight so the publishers unblock.
        let mut published_total = 0;
        while handles.iter().any(|h| !h.is_finished()) {
            let _ = learner.receive_chunk(Duration::from_millis(50), 0..=u64::MAX);
        }
        for handle in handles {
            let (worker, published, error) = handle
                .join()
                .map_err(|_| anyhow::anyhow!("a worker thread panicked"))?;
            if let Some(error) = error {
                anyhow::bail!("worker {} could not publish: {error}", worker.worker_id());
            }
            published_total += published;
            workers.push(worker);
        }
        while learner
            .receive_chunk(Duration::from_millis(200), 0..=u64::MAX)
            .is_some()
        {}
        let chunk_bytes = message_len(&chunk);
        // The first chunk starts the clock: it is not counted in the rate.
        let counted = received.saturating_sub(1);
        let counted_bytes = counted * chunk_bytes as u64;
        figures.insert(
            format!("trajectory_{name}_chunk_mb"),
            (chunk_bytes as f64 / 1e6).into(),
        );
        figures.insert(
            format!("trajectory_{name}_mb_per_s"),
            (counted_bytes as f64 / 1e6 / elapsed_s.max(1e-9)).into(),
        );
        figures.insert(
            format!("trajectory_{name}_chunks_per_s"),
            (counted as f64 / elapsed_s.max(1e-9)).into(),
        );
        figures.insert(
            format!("trajectory_{name}_published"),
            published_total.into(),
        );
        figures.insert(format!("trajectory_{name}_received"), received.into());
    }
    figures.insert("lost".into(), learner.counters.lost.into());
    figures.insert("malformed".into(), learner.counters.malformed.into());
    Ok(serde_json::Value::Object(figures))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_size_chunks_pass_the_learners_checks_and_have_the_real_size() {
        for with_scans in [false, true] {
            let chunk = full_size_chunk(4, 3, with_scans);
            let header = common::wire::Header {
                run_id: 9,
                sender_id: 1,
                policy_version: 2,
                sequence: 1,
            };
            let bytes = common::wire::encode_trajectory(&header, &chunk);
            assert_eq!(bytes.len(), message_len(&chunk));
            let (_, message) = common::wire::decode(&bytes).expect("decodes");
            assert!(matches!(message, common::wire::Message::Trajectory(_)));
        }
        // 256 × 24 without scans: (25 frames × 241 + 24 steps × 68) floats per env.
        let chunk = full_size_chunk(CHUNK_ENVS, CHUNK_STEPS, false);
        let floats = CHUNK_ENVS
            * (25 * (HISTORY_DIM + COMMAND_DIM + PRIVILEGED_DIM)
                + 24 * (PROPRIO_DIM + 2 * NUM_JOINTS + 2));
        assert!(message_len(&chunk) > 4 * floats);
    }
}
