//! Learner and workers as separate processes over the real Zenoh bus on loopback (issue 5
//! §6–7). The scenarios share two cores, so they run one at a time.

use common::wire::{self, EpisodeStatistics, Header, Message, TrajectoryChunk};
use integration::{free_port, wait_until, TestRun};
use std::sync::Mutex;
use std::time::Duration;
use zenoh::Wait;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

const LONG: Duration = Duration::from_secs(240);

/// The learner command line, built from the current source by this crate.
const LEARNER: &str = env!("CARGO_BIN_EXE_ppl-learner");

/// The `--set` that makes the learner listen where its workers connect (workers keep the
/// config's own listen endpoint: any free port).
fn listen_on(port: u16) -> String {
    format!("bus.listen=[\"tcp/127.0.0.1:{port}\"]")
}

fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

#[test]
fn learner_and_two_workers_run_three_iterations() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let port = free_port();
    let run = TestRun::new("three_iterations", "", LEARNER);
    let listen = listen_on(port);
    let connect = endpoint(port);
    // Workers first: they wait for the learner's weights, so both take part from the start
    // (three small iterations last about a second).
    let mut worker_1 = run.spawn(
        "worker-1",
        &["worker", "--connect", &connect, "--worker-id", "1"],
    );
    let mut worker_2 = run.spawn(
        "worker-2",
        &["worker", "--connect", &connect, "--worker-id", "2"],
    );
    std::thread::sleep(Duration::from_secs(1));
    let mut learner = run.spawn(
        "learner",
        &["train", "--max-iterations", "3", "--set", &listen],
    );
    assert!(
        learner.wait_success(LONG),
        "learner failed:\n{}",
        learner.log()
    );
    let metrics = run.metrics();
    let iterations: Vec<f64> = metrics
        .iter()
        .filter_map(|m| m["iteration"].as_f64())
        .collect();
    assert_eq!(iterations, [1.0, 2.0, 3.0]);
    for record in &metrics {
        for key in [
            "wall_s",
            "env_steps",
            "mean_reward",
            "policy_lag",
            "collect_s",
            "learn_s",
        ] {
            assert!(record.get(key).is_some(), "{key} missing in {record}");
        }
        assert!(record["tracking_lin_vel"]
            .as_f64()
            .is_some_and(|t| (0.0..=1.0).contains(&t)));
        assert!(record["policy_lag"].as_f64().is_some_and(|lag| lag <= 1.0));
    }
    assert_eq!(metrics[2]["env_steps"].as_f64(), Some(3.0 * 384.0));
    // Both workers stop on the learner's stop message.
    assert!(
        worker_1.wait_success(Duration::from_secs(30)),
        "worker 1:\n{}",
        worker_1.log()
    );
    assert!(
        worker_2.wait_success(Duration::from_secs(30)),
        "worker 2:\n{}",
        worker_2.log()
    );
    assert!(run.run_dir().join("checkpoint.bin").exists());
}

#[test]
fn a_killed_worker_leaves_training_going_and_can_rejoin() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let port = free_port();
    let run = TestRun::new("worker_rejoins", "", LEARNER);
    let listen = listen_on(port);
    let mut learner = run.spawn(
        "learner",
        &["train", "--max-iterations", "100000", "--set", &listen],
    );
    let connect = endpoint(port);
    let mut worker_1 = run.spawn(
        "worker-1",
        &["worker", "--connect", &connect, "--worker-id", "1"],
    );
    let _worker_2 = run.spawn(
        "worker-2",
        &["worker", "--connect", &connect, "--worker-id", "2"],
    );
    assert!(
        wait_until(LONG, || run.last_iteration() >= 2),
        "no progress:\n{}",
        learner.log()
    );
    worker_1.kill();
    let killed_at = run.last_iteration();
    assert!(
        wait_until(LONG, || run.last_iteration() >= killed_at + 2),
        "training stalled after a worker died:\n{}",
        learner.log()
    );
    let _worker_1_again = run.spawn(
        "worker-1b",
        &["worker", "--connect", &connect, "--worker-id", "1"],
    );
    let live_workers = || {
        run.metrics()
            .last()
            .and_then(|m| m["charts/live_workers"].as_f64())
            .unwrap_or(0.0)
    };
    let rejoined_from = run.last_iteration();
    assert!(
        wait_until(LONG, || live_workers() == 2.0
            && run.last_iteration() > rejoined_from + 1),
        "worker 1 did not rejoin:\n{}",
        learner.log()
    );
    assert!(
        learner.child.try_wait().ok().flatten().is_none(),
        "the learner kept running"
    );
}

fn small_chunk() -> TrajectoryChunk {
    use common::layout::*;
    let (n, t) = (1usize, 1usize);
    TrajectoryChunk {
        num_envs: n as u32,
        num_steps: t as u32,
        scan_dim: 0,
        history: vec![0.0; (t + 1) * n * HISTORY_DIM],
        command: vec![0.0; (t + 1) * n * COMMAND_DIM],
        privileged: vec![0.0; (t + 1) * n * PRIVILEGED_DIM],
        ground_scan: Vec::new(),
        space_scan: Vec::new(),
        next_proprio: vec![0.0; t * n * PROPRIO_DIM],
        actions: vec![0.0; t * n * NUM_JOINTS],
        action_mean: vec![0.0; t * n * NUM_JOINTS],
        action_std: vec![1.0; NUM_JOINTS],
        log_prob: vec![0.0; t * n],
        rewards: vec![0.0; t * n],
        dones: vec![0; t * n],
        timeouts: vec![0; t * n],
        episodes: EpisodeStatistics::default(),
        curriculum: Default::default(),
    }
}

#[test]
fn malformed_and_foreign_messages_are_refused_and_counted() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let port = free_port();
    let run = TestRun::new("refusals", "", LEARNER);
    let listen = listen_on(port);
    let learner = run.spawn(
        "learner",
        &["train", "--max-iterations", "100000", "--set", &listen],
    );
    let connect = endpoint(port);
    let _worker = run.spawn(
        "worker-1",
        &["worker", "--connect", &connect, "--worker-id", "1"],
    );
    assert!(
        wait_until(LONG, || run.last_iteration() >= 1),
        "no progress:\n{}",
        learner.log()
    );

    let config = zenoh::Config::from_json5(&format!(
        r#"{{ mode: "peer", connect: {{ endpoints: ["{connect}"] }}, scouting: {{ multicast: {{ enabled: false }} }} }}"#
    ))
    .expect("zenoh config");
    let session = zenoh::open(config).wait().expect("zenoh session");
    let keys = common::keys::RunKeys::new(&run.name);
    let publisher = session
        .declare_publisher(keys.trajectory(99))
        .wait()
        .expect("publisher");
    std::thread::sleep(Duration::from_millis(500));
    publisher
        .put(b"definitely not a PPL message".to_vec())
        .wait()
        .expect("put garbage");
    let foreign = Header {
        run_id: 0xdead_beef,
        sender_id: 99,
        policy_version: 0,
        sequence: 1,
    };
    let bytes = wire::encode(&foreign, &Message::Trajectory(Box::new(small_chunk())));
    publisher.put(bytes).wait().expect("put foreign");
    // This run's id, from its checkpoint: a chunk of this run but one step long where the
    // run's chunks are 24 cannot join a batch; it is refused at the door, not in the update.
    let checkpoint = run.run_dir().join("checkpoint.bin");
    assert!(wait_until(LONG, || checkpoint.exists()), "no checkpoint");
    let run_id = learner::run_checkpoint::RunCheckpoint::read(&checkpoint)
        .expect("checkpoint after iteration 1")
        .run_id;
    let short = Header {
        run_id,
        sender_id: 98,
        policy_version: 0,
        sequence: 1,
    };
    let bytes = wire::encode(&short, &Message::Trajectory(Box::new(small_chunk())));
    publisher.put(bytes).wait().expect("put short");

    let counted = |key: &str| {
        run.metrics()
            .last()
            .and_then(|m| m[key].as_f64())
            .is_some_and(|count| count >= 1.0)
    };
    assert!(
        wait_until(LONG, || counted("bus/malformed")
            && counted("bus/foreign_run")
            && counted("bus/wrong_length")),
        "refusals not counted: {:?}\n{}",
        run.metrics().last(),
        learner.log()
    );
    // Forged weights of another run on this run's weights key: the worker stays bound to
    // its learner's run, refuses them, and training goes on.
    let forged = Header {
        run_id: 0xdead_beef,
        sender_id: 0,
        policy_version: 1_000_000,
        sequence: 1,
    };
    let bytes = wire::encode(
        &forged,
        &Message::Weights(wire::WeightsMessage {
            safetensors: b"not even safetensors".to_vec(),
        }),
    );
    session
        .put(keys.weights(), bytes)
        .wait()
        .expect("put forged weights");
    let refused_at = run.last_iteration();
    assert!(
        wait_until(LONG, || run.last_iteration() >= refused_at + 2),
        "training stopped"
    );
    assert!(learner.log().contains("refused a trajectory message"));
    let worker_log = std::fs::read_to_string(run.dir.join("worker-1.log")).unwrap_or_default();
    assert!(
        worker_log.contains("refused weights of another run"),
        "worker log:\n{worker_log}"
    );
}

#[test]
fn a_killed_learner_resumes_from_its_checkpoint_and_workers_carry_on() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let port = free_port();
    let run = TestRun::new("resume", "", LEARNER);
    let listen = listen_on(port);
    let mut learner = run.spawn(
        "learner",
        &["train", "--max-iterations", "50", "--set", &listen],
    );
    let connect = endpoint(port);
    let mut worker = run.spawn(
        "worker-1",
        &["worker", "--connect", &connect, "--worker-id", "1"],
    );
    assert!(
        wait_until(LONG, || run.last_iteration() >= 3),
        "no progress:\n{}",
        learner.log()
    );
    learner.kill();
    let before = run.last_iteration();
    let mut resumed = run.spawn(
        "learner-resumed",
        &[
            "train",
            "--resume",
            "--max-iterations",
            "6",
            "--set",
            &listen,
        ],
    );
    assert!(
        resumed.wait_success(LONG),
        "resumed learner failed:\n{}",
        resumed.log()
    );
    let iterations: Vec<u64> = run
        .metrics()
        .iter()
        .filter_map(|m| m["iteration"].as_f64())
        .map(|i| i as u64)
        .collect();
    // The checkpoint is written every iteration: the resumed run continues after the last
    // one that reached the disk, without starting over.
    let after_resume: Vec<u64> = iterations.iter().copied().skip(before as usize).collect();
    assert!(!after_resume.is_empty(), "{iterations:?}");
    assert!(
        after_resume[0] >= before.saturating_sub(1) && after_resume[0] <= before + 1,
        "{iterations:?}"
    );
    assert_eq!(iterations.last(), Some(&6));
    // The same worker process served both learners and stopped when told.
    assert!(
        worker.wait_success(Duration::from_secs(30)),
        "worker:\n{}",
        worker.log()
    );
}

#[test]
fn cluster_mode_through_a_router_with_scouting_off() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let router_port = free_port();
    let router_endpoint = endpoint(router_port);
    let client = format!("mode = \"client\"\nconnect = [\"{router_endpoint}\"]\nlisten = []");
    let run = TestRun::new("cluster", &client, LEARNER);
    let mut router = integration::spawn_learner_binary(
        &run,
        "router",
        &["router", "--listen", &router_endpoint],
    );
    std::thread::sleep(Duration::from_millis(500));
    let mut learner = run.spawn("learner", &["train", "--max-iterations", "2"]);
    let _worker_1 = run.spawn("worker-1", &["worker", "--worker-id", "1"]);
    let _worker_2 = run.spawn("worker-2", &["worker", "--worker-id", "2"]);
    assert!(
        learner.wait_success(LONG),
        "learner failed:\n{}\nrouter:\n{}",
        learner.log(),
        router.log()
    );
    assert_eq!(run.last_iteration(), 2);
    router.kill();
}

#[test]
fn local_mode_trains_with_one_command() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let run = TestRun::new("local_mode", "local_workers = 2", LEARNER);
    let mut learner = run.spawn("learner", &["train", "--local", "--max-iterations", "2"]);
    assert!(
        learner.wait_success(LONG),
        "local training failed:\n{}",
        learner.log()
    );
    assert_eq!(run.last_iteration(), 2);
    assert!(run.run_dir().join("worker-1.log").exists());
    assert!(run.run_dir().join("worker-2.log").exists());
    assert!(run.run_dir().join("config.toml").exists());
}

#[test]
fn a_resumed_local_crawl_run_continues_at_its_curriculum_levels() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let run = TestRun::new("resume_curriculum", "local_workers = 2", LEARNER);
    // The first leg draws every environment's level from 0..=7; the resumed leg's config
    // says 0, which is where new workers would start if the checkpoint lost the curriculum.
    let leg = |log: &str, resume: bool, iterations: &str, initial_max_level: &str| {
        let level = format!("sim.curriculum_initial_max_level={initial_max_level}");
        let mut args = vec!["train", "--local", "--max-iterations", iterations];
        if resume {
            args.push("--resume");
        }
        args.extend(["--set", "sim.terrain=\"crawl_mix\"", "--set", &level]);
        let mut learner = run.spawn(log, &args);
        assert!(
            learner.wait_success(LONG),
            "{log} failed:\n{}",
            learner.log()
        );
    };
    leg("learner", false, "3", "7");
    let before = run.metrics();
    let last_before = before.last().expect("metrics of the first leg").clone();
    let level_before = last_before["curriculum/env_mean_level"]
        .as_f64()
        .expect("the env-level curriculum metric");
    assert!(
        level_before >= 1.5,
        "levels drawn from 0..=7: {level_before}"
    );

    leg("learner-resumed", true, "5", "0");
    let after = run.metrics();
    let first_after = &after[before.len()];
    assert_eq!(
        first_after["iteration"].as_f64(),
        Some(4.0),
        "{first_after}"
    );
    // The workers of the resumed leg drew their levels from the checkpoint's distribution:
    // the mean stays where it was, within sampling and a few demotions, far from 0.
    let level_after = first_after["curriculum/env_mean_level"]
        .as_f64()
        .expect("the env-level curriculum metric");
    assert!(
        (level_after - level_before).abs() <= 1.5,
        "mean level {level_before} before the stop, {level_after} after"
    );
    // The counters and the recent-episode window continue rather than restart.
    for key in ["env_steps", "wall_s"] {
        let (b, a) = (last_before[key].as_f64(), first_after[key].as_f64());
        assert!(a > b, "{key}: {b:?} then {a:?}");
    }
    let window = |record: &serde_json::Value| record["episode/count_in_window"].as_f64();
    if let (Some(b), Some(a)) = (window(&last_before), window(first_after)) {
        assert!(a >= b.min(100.0), "episode window {b} before, {a} after");
    }
    let resumed_log =
        std::fs::read_to_string(run.run_dir().join("worker-1.log")).unwrap_or_default();
    assert!(
        resumed_log.contains("environments start at the run's curriculum levels"),
        "worker log:\n{resumed_log}"
    );
}

/// SLURM, systemd and Kubernetes stop a job with SIGTERM before they kill it. The learner
/// treats it as Ctrl-C: it writes its final checkpoint, tells its workers to stop, and they
/// exit cleanly rather than being killed.
#[test]
fn sigterm_stops_a_local_run_with_its_final_checkpoint_and_clean_workers() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // The periodic checkpoint never comes in this run: only the stop can write one.
    let run = TestRun::new("sigterm", "local_workers = 2", LEARNER);
    let mut learner = run.spawn(
        "learner",
        &["train", "--local", "--set", "bus.checkpoint_every=1000"],
    );
    assert!(
        wait_until(LONG, || run.last_iteration() >= 2),
        "no iterations:\n{}",
        learner.log()
    );
    let sent = std::process::Command::new("kill")
        .args(["-TERM", &learner.child.id().to_string()])
        .status()
        .expect("run kill");
    assert!(sent.success());
    assert!(
        learner.wait_success(LONG),
        "the learner did not exit cleanly on SIGTERM:\n{}",
        learner.log()
    );
    let log = learner.log();
    assert!(log.contains("stopped (interrupted)"), "{log}");
    assert!(
        !log.contains("did not stop"),
        "a worker had to be killed:\n{log}"
    );
    let checkpoint =
        learner::run_checkpoint::RunCheckpoint::read(&run.run_dir().join("checkpoint.bin"))
            .expect("the final checkpoint");
    assert_eq!(checkpoint.iteration, run.last_iteration());
    for worker_log in ["worker-1.log", "worker-2.log"] {
        let text = std::fs::read_to_string(run.run_dir().join(worker_log)).unwrap_or_default();
        assert!(
            text.contains("worker stopped") && text.contains("interrupted"),
            "{worker_log}:\n{text}"
        );
    }
}
