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
    // The learner first, and the workers once it listens: a worker started earlier retries
    // its connection after 1, 2, 4 s, and three small iterations (about a second) could end
    // between two tries, leaving it waiting for a stop that was sent before it came. Started
    // on a listening endpoint, both connect at once; the learner waits for their chunks.
    let mut learner = run.spawn(
        "learner",
        &["train", "--max-iterations", "3", "--set", &listen],
    );
    assert!(
        wait_until(LONG, || std::net::TcpStream::connect(("127.0.0.1", port))
            .is_ok()),
        "the learner never listened:\n{}",
        learner.log()
    );
    let mut worker_1 = run.spawn(
        "worker-1",
        &["worker", "--connect", &connect, "--worker-id", "1"],
    );
    let mut worker_2 = run.spawn(
        "worker-2",
        &["worker", "--connect", &connect, "--worker-id", "2"],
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

/// A valid one-env chunk of `t` steps, acted with the weights of learner incarnation
/// `learner_incarnation`.
fn small_chunk(t: usize, learner_incarnation: u64) -> TrajectoryChunk {
    use common::layout::*;
    let n = 1usize;
    TrajectoryChunk {
        num_envs: n as u32,
        num_steps: t as u32,
        ground_scan_dim: 0,
        space_scan_dim: 0,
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
        learner_incarnation,
        worker_incarnation: 0,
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
        // As the workers publish: a full send queue waits instead of dropping. With the
        // default (drop), the 150 kB scanned chunk below was once lost in CI while the
        // learner was busy, and its refusal never counted.
        .congestion_control(zenoh::qos::CongestionControl::Block)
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
    let bytes = wire::encode(&foreign, &Message::Trajectory(Box::new(small_chunk(1, 0))));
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
    let bytes = wire::encode(&short, &Message::Trajectory(Box::new(small_chunk(1, 0))));
    publisher.put(bytes).wait().expect("put short");
    // A chunk of this run and length, at this learner's version, acted with the weights of
    // another learner incarnation (one that crashed before this one resumed): refused.
    let previous = Header {
        run_id,
        sender_id: 97,
        policy_version: 1,
        sequence: 1,
    };
    let bytes = wire::encode(
        &previous,
        &Message::Trajectory(Box::new(small_chunk(24, 0x01d_1ea7))),
    );
    publisher
        .put(bytes)
        .wait()
        .expect("put previous incarnation");
    // A chunk of this run and length with scans, where this flat run takes none (a worker
    // started on the crawl mix): refused too, so the counter reaches 2.
    let with_scans = Header {
        run_id,
        sender_id: 96,
        policy_version: 1,
        sequence: 1,
    };
    let mut scanned = small_chunk(24, 0);
    let scan_values = 25 * common::layout::SCAN_HALF_DIM;
    scanned.ground_scan_dim = common::layout::SCAN_HALF_DIM as u32;
    scanned.space_scan_dim = common::layout::SCAN_HALF_DIM as u32;
    scanned.ground_scan = vec![0.5; scan_values];
    scanned.space_scan = vec![0.5; scan_values];
    let bytes = wire::encode(&with_scans, &Message::Trajectory(Box::new(scanned)));
    publisher.put(bytes).wait().expect("put scans");

    let counted_at_least = |key: &str, least: f64| {
        run.metrics()
            .last()
            .and_then(|m| m[key].as_f64())
            .is_some_and(|count| count >= least)
    };
    let counted = |key: &str| counted_at_least(key, 1.0);
    assert!(
        wait_until(LONG, || counted("bus/malformed")
            && counted("bus/foreign_run")
            && counted_at_least("bus/wrong_length", 2.0)
            && counted("bus/previous_learner")),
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

    // `learner plot` reads train.mcap: every metric with a value in metrics.jsonl has
    // points in the series the figures draw, namespaced ones (`episode/…`, `charts/…`) too.
    let jsonl = learner::train_log::read_metrics_jsonl(&run.run_dir().join("metrics.jsonl"))
        .expect("metrics.jsonl");
    let series =
        learner::train_log::read_train_log(&run.run_dir().join("train.mcap")).expect("train.mcap");
    let mut checked = 0;
    for name in jsonl.iter().flat_map(|record| {
        record
            .values
            .iter()
            .filter(|(_, value)| value.is_finite())
            .map(|(name, _)| name.clone())
    }) {
        let points = series.get(&name).map(Vec::as_slice).unwrap_or_default();
        assert!(
            points.iter().any(|(_, _, value)| value.is_finite()),
            "{name} has values in metrics.jsonl but none in train.mcap"
        );
        checked += 1;
    }
    assert!(checked > 50, "only {checked} values checked");
    for key in [
        "charts/env_steps_per_s",
        "charts/learning_rate",
        "losses/value_loss",
    ] {
        assert!(series.contains_key(key), "{key} missing from train.mcap");
    }
    let written = learner::plot::plot_run(&run.run_dir(), None).expect("plots");
    assert!(written.len() >= 4, "{written:?}");
    // A flat run has no terrain curriculum, so no (empty) curriculum figure.
    assert!(
        written.iter().all(|path| !path.ends_with("curriculum.png")),
        "{written:?}"
    );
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

    leg("learner-resumed", true, "8", "0");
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
    // For one episode length (20 s; the leg runs 2.4 s of it: five iterations of 24 steps) no level moves: the restarted
    // robots all start at once and their falls would demote long before any crossing is
    // judged (issue 16: 0.6 levels lost in six iterations of a crawl run).
    let resumed_levels: Vec<f64> = after[before.len()..]
        .iter()
        .map(|record| {
            record["curriculum/env_mean_level"]
                .as_f64()
                .unwrap_or(f64::NAN)
        })
        .collect();
    assert_eq!(resumed_levels.len(), 5, "{resumed_levels:?}");
    assert!(
        resumed_levels.iter().all(|&level| level == level_after),
        "the levels moved while the curriculum was paused: {resumed_levels:?}"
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

/// Each privileged view (issue 18) reaches the learner at its own size: a local crawl run per
/// view trains, the learner's record shows both halves spread (not the constant a blind
/// critic would read; the elevation map has no space half), the checkpoint's encoders take
/// the view's widths, and resuming under another view is refused naming both.
#[test]
fn every_privileged_view_reaches_the_learner_at_its_own_size() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // (view, encoders, scan widths): PPL, w/o PCT, the elevation map's two variants, w/o MLP,
    // DIS.
    for (view, encoder, widths) in [
        ("polar_point_cloud", "mlp", (720, 720)),
        ("cartesian_point_cloud", "mlp", (2160, 2160)),
        ("elevation_map", "mlp", (187, 0)),
        ("cartesian_point_cloud", "point_net", (2160, 2160)),
        ("depth_images", "cnn", (512, 512)),
    ] {
        let run = TestRun::new(
            &format!("view_{view}_{encoder}"),
            "local_workers = 2",
            LEARNER,
        );
        let view_key = format!("sim.privileged_view=\"{view}\"");
        let encoder_key = format!("network.terrain_encoder=\"{encoder}\"");
        let crawl = [
            "--set",
            "sim.terrain=\"crawl_mix\"",
            "--set",
            &view_key,
            "--set",
            &encoder_key,
        ];
        let mut args = vec!["train", "--local", "--max-iterations", "1"];
        args.extend(crawl);
        let mut learner = run.spawn("learner", &args);
        assert!(
            learner.wait_success(LONG),
            "{view}: local training failed:\n{}",
            learner.log()
        );
        let metrics = run.metrics();
        let last = metrics.last().expect("an iteration's record");
        let spread = |key: &str| last[key].as_f64().unwrap_or(f64::NAN);
        let (ground, space) = (
            spread("inputs/ground_scan_std"),
            spread("inputs/space_scan_std"),
        );
        assert!(ground > 1e-3, "{view}: ground half spread {ground}");
        if widths.1 > 0 {
            assert!(space > 1e-3, "{view}: space half spread {space}");
        } else {
            assert_eq!(space, 0.0, "{view}: no space half");
        }
        let (_, trainer) =
            learner::train::read_trainer(&run.run_dir(), &common::config::PpoConfig::default())
                .expect("the run's checkpoint");
        let layout = trainer.networks().layout();
        assert_eq!(layout.scan_dims(), widths, "{view}");
        let kind = match layout.encoder(common::nn::Network::GroundEncoder) {
            common::nn::EncoderShape::Mlp(_) => "mlp",
            common::nn::EncoderShape::PointNet(_) => "point_net",
            common::nn::EncoderShape::Cnn(_) => "cnn",
        };
        assert_eq!(kind, encoder, "{view}");

        if encoder == "point_net" {
            // Resumed with MLP encoders (the key left out), the run is refused, naming both.
            let mut resumed = vec!["train", "--local", "--max-iterations", "2", "--resume"];
            resumed.extend(["--set", "sim.terrain=\"crawl_mix\"", "--set", &view_key]);
            let mut other = run.spawn("learner-other-encoders", &resumed);
            let status = other.wait_exit(LONG).expect("refused at start");
            let log = other.log();
            assert!(!status.success(), "resumed with other encoders:\n{log}");
            assert!(
                log.contains("PointNet") && log.contains("Mlp"),
                "the refusal names both encoders:\n{log}"
            );
        }

        if view == "elevation_map" {
            let mut resumed = vec!["train", "--local", "--max-iterations", "2", "--resume"];
            resumed.extend(["--set", "sim.terrain=\"crawl_mix\""]);
            let mut other = run.spawn("learner-other-view", &resumed);
            let status = other.wait_exit(LONG).expect("refused at start");
            let log = other.log();
            assert!(!status.success(), "resumed under another view:\n{log}");
            assert!(
                log.contains("187 + 0") && log.contains("PolarPointCloud"),
                "the refusal names both views:\n{log}"
            );
        }
    }
}

/// A canonicalized run (`network.mirror_canonicalization`, issue 16) end to end: the workers
/// act with the weights' canonicalization and the learner trains on the mirrored batch, so
/// the first update's π_old is the policy the workers acted with (at policy lag 0 the
/// densities agree to float noise; a side that did not canonicalize would differ on every
/// right-side-first row), and the run's checkpoint and export stay canonicalized.
#[test]
fn a_canonicalized_crawl_run_acts_and_learns_the_same_policy() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let run = TestRun::new("canonical", "local_workers = 2", LEARNER);
    let args = [
        "train",
        "--local",
        "--max-iterations",
        "2",
        "--set",
        "sim.terrain=\"crawl_mix\"",
        "--set",
        "network.mirror_canonicalization=true",
        "--set",
        "ppo.initial_action_std=0.2",
    ];
    let mut learner = run.spawn("learner", &args);
    assert!(
        learner.wait_success(LONG),
        "canonicalized training failed:\n{}",
        learner.log()
    );
    let metrics = run.metrics();
    let first = metrics.first().expect("the first iteration's record");
    let gap = first["charts/acting_log_prob_gap"]
        .as_f64()
        .unwrap_or(f64::NAN);
    assert!(
        gap < 1e-3,
        "acting and reference densities differ by {gap}: {first}"
    );
    let (_, trainer) =
        learner::train::read_trainer(&run.run_dir(), &common::config::PpoConfig::default())
            .expect("the run's checkpoint");
    assert!(trainer.mirror_canonicalization());
    let exported = run.run_dir().join("policy.safetensors");
    let exported_arg = exported.to_string_lossy().into_owned();
    let mut export = run.spawn("export", &["export", "--out", &exported_arg]);
    assert!(
        export.wait_success(LONG),
        "export failed:\n{}",
        export.log()
    );
    let bytes = std::fs::read(&exported).expect("the exported policy");
    let policy = common::nn::PolicyNetworks::from_safetensors(&bytes).expect("policy loads");
    assert!(policy.config().mirror_canonicalization);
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
    learner.terminate();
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

/// A worker checks for a stop between two env steps, not only between chunks: with chunks
/// that take longer to simulate than the grace `train --local` gives its workers at the end
/// (5 s), every worker still stops cleanly, dropping its partial chunk.
#[test]
fn workers_stop_mid_chunk_when_a_chunk_outlasts_the_grace() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let run = TestRun::new("stop_mid_chunk", "local_workers = 2", LEARNER);
    // 8 envs × 6,000 steps: one chunk is well over the 5 s grace here (checked below); the
    // one iteration takes one chunk, and the stop comes while both workers are inside their
    // next one.
    let mut learner = run.spawn(
        "learner",
        &[
            "train",
            "--local",
            "--max-iterations",
            "1",
            "--set",
            "ppo.steps_per_env=6000",
            "--set",
            "ppo.batch_env_steps=48000",
        ],
    );
    assert!(
        learner.wait_success(LONG),
        "the learner failed:\n{}",
        learner.log()
    );
    let collect_s = run.metrics()[0]["collect_s"].as_f64().expect("collect_s");
    assert!(
        collect_s > 5.0,
        "a chunk took {collect_s} s, within the grace: the test needs longer chunks"
    );
    let log = learner.log();
    assert!(
        !log.contains("did not stop"),
        "a worker had to be killed:\n{log}"
    );
    let worker_logs: Vec<String> = ["worker-1.log", "worker-2.log"]
        .iter()
        .map(|name| std::fs::read_to_string(run.run_dir().join(name)).unwrap_or_default())
        .collect();
    for text in &worker_logs {
        assert!(text.contains("worker stopped"), "{text}");
    }
    assert!(
        worker_logs
            .iter()
            .any(|text| text.contains("stopped mid-chunk")),
        "no worker was inside a chunk at the stop:\n{worker_logs:?}"
    );
}

/// `ops/<file>` with its certificate paths under `certs` and its endpoint replaced.
fn ops_tls_config(
    file: &str,
    certs: &std::path::Path,
    endpoint_from: &str,
    endpoint: &str,
) -> String {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../ops")
        .join(file);
    let text = std::fs::read_to_string(&path).expect("ops TLS config");
    assert!(text.contains(endpoint_from), "{file} names {endpoint_from}");
    text.replace(endpoint_from, endpoint)
        .replace("\"certs/", &format!("\"{}/", certs.display()))
}

/// Runs `ops/make-certs.sh` into `dir`; `false` when openssl is missing.
fn make_certs(dir: &std::path::Path, clients: &[&str]) -> bool {
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../ops/make-certs.sh");
    let status = std::process::Command::new("bash")
        .arg(script)
        .arg(dir)
        .arg("localhost,127.0.0.1")
        .args(clients)
        .stdout(std::process::Stdio::null())
        .status()
        .expect("bash runs ops/make-certs.sh");
    status.success()
}

/// Iterations of the TLS run: enough that the five forgeries (1 s) arrive while it still
/// trains on a fast machine (12 finished before them on a Zen 4 core).
const TLS_RUN_ITERATIONS: u64 = 60;

/// The shipped `ops/router-tls.json5`: mutual TLS and an access-control list by role
/// (certificate common name). A learner and a worker train through it; a worker whose
/// certificate comes from another CA cannot connect; and a peer holding a real *worker*
/// certificate can neither publish weights nor stop the run.
#[test]
fn cluster_over_mutual_tls_and_the_acl_refuses_foreign_certificates_and_forged_weights() {
    if std::process::Command::new("openssl")
        .arg("version")
        .output()
        .is_err()
    {
        assert!(
            std::env::var("PPL_REQUIRE_OPENSSL").as_deref() != Ok("1"),
            "PPL_REQUIRE_OPENSSL=1 but openssl is not installed"
        );
        eprintln!("skipped: openssl is not installed (ops/make-certs.sh needs it)");
        return;
    }
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let router_port = free_port();
    let tls_endpoint = format!("tls/127.0.0.1:{router_port}");
    let run = TestRun::new("cluster_tls", "", LEARNER);
    let certs = run.dir.join("certs");
    let intruder_certs = run.dir.join("intruder-certs");
    assert!(
        make_certs(&certs, &["learner", "worker"]),
        "ops/make-certs.sh failed"
    );
    // Another authority's certificate, with a role the cluster knows.
    assert!(
        make_certs(&intruder_certs, &["worker"]),
        "ops/make-certs.sh failed"
    );

    // The shipped configs, pointed at this test's certificates and port.
    let router_file = run.dir.join("router-tls.json5");
    let router_text = ops_tls_config(
        "router-tls.json5",
        &certs,
        "tls/0.0.0.0:7448",
        &tls_endpoint,
    );
    std::fs::write(&router_file, router_text).expect("router config");
    let client_file = |name: &str, dir: &std::path::Path, tag: &str| {
        let text = ops_tls_config(
            "client-tls.json5",
            dir,
            "tls/router.example:7448",
            &tls_endpoint,
        )
        .replace("client-key.pem", &format!("{name}-key.pem"))
        .replace("client.pem", &format!("{name}.pem"));
        let file = run.dir.join(format!("client-{name}-{tag}.json5"));
        std::fs::write(&file, text).expect("client config");
        file
    };
    let set_file = |file: &std::path::Path| format!("bus.zenoh_config_file=\"{}\"", file.display());
    let learner_file = client_file("learner", &certs, "cluster");
    let worker_file = client_file("worker", &certs, "cluster");
    let intruder_file = client_file("worker", &intruder_certs, "intruder");

    let router_config = router_file.display().to_string();
    let mut router = integration::spawn_learner_binary(
        &run,
        "router",
        &["router", "--zenoh-config", &router_config],
    );
    std::thread::sleep(Duration::from_millis(1000));
    let mut learner = run.spawn(
        "learner",
        &[
            "train",
            "--max-iterations",
            &TLS_RUN_ITERATIONS.to_string(),
            "--set",
            &set_file(&learner_file),
        ],
    );
    // The intruder's TLS handshake fails: its session cannot open and the worker exits with
    // an error, having sent nothing.
    let mut intruder = run.spawn(
        "intruder",
        &[
            "worker",
            "--worker-id",
            "9",
            "--set",
            &set_file(&intruder_file),
        ],
    );
    let intruder_status = intruder.wait_exit(Duration::from_secs(60));
    assert!(
        intruder_status.is_some_and(|status| !status.success()),
        "a worker with another authority's certificate ran ({intruder_status:?}):\n{}\nrouter:\n{}",
        intruder.log(),
        router.log()
    );
    assert_eq!(
        run.last_iteration(),
        0,
        "nothing trained before a real worker joined"
    );

    // A second holder of the worker certificate watches the weights key (allowed), and
    // a third tries to publish weights and a stop (not allowed for a worker).
    let worker_session = || {
        let config = zenoh::Config::from_file(&worker_file).expect("worker client config");
        zenoh::open(config)
            .wait()
            .expect("a worker certificate may connect")
    };
    let keys = common::keys::RunKeys::new(&run.name);
    let watcher = worker_session();
    let seen = watcher
        .declare_subscriber(keys.weights())
        .wait()
        .expect("a worker may subscribe to weights");
    let worker = run.spawn(
        "worker",
        &[
            "worker",
            "--worker-id",
            "1",
            "--set",
            &set_file(&worker_file),
        ],
    );
    let checkpoint = run.run_dir().join("checkpoint.bin");
    assert!(
        wait_until(LONG, || checkpoint.exists()),
        "no checkpoint over TLS:\n{}\nrouter:\n{}\nworker:\n{}",
        learner.log(),
        router.log(),
        worker.log()
    );
    let run_id = learner::run_checkpoint::RunCheckpoint::read(&checkpoint)
        .expect("checkpoint after iteration 1")
        .run_id;
    let forger = worker_session();
    for sequence in 1..=5 {
        let header = Header {
            run_id,
            sender_id: 0,
            policy_version: 1_000_000,
            sequence,
        };
        let weights = wire::encode(
            &header,
            &Message::Weights(wire::WeightsMessage {
                safetensors: b"forged weights".to_vec(),
            }),
        );
        let stop = wire::encode(
            &header,
            &Message::Control(wire::ControlMessage::Stop {
                reason: "forged stop".to_owned(),
            }),
        );
        // The put itself succeeds locally; the router drops it.
        forger.put(keys.weights(), weights).wait().expect("put");
        forger.put(keys.control(), stop).wait().expect("put");
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(
        run.last_iteration() < TLS_RUN_ITERATIONS,
        "the forgeries came while the run was training"
    );
    assert!(
        learner.wait_success(LONG),
        "learner over TLS failed:\n{}\nrouter:\n{}\nworker:\n{}",
        learner.log(),
        router.log(),
        worker.log()
    );
    assert_eq!(
        run.last_iteration(),
        TLS_RUN_ITERATIONS,
        "the forged stop did not end the run"
    );
    let mut real = 0;
    while let Ok(Some(sample)) = seen.try_recv() {
        let (header, _) =
            wire::decode(&sample.payload().to_bytes()).expect("only real weights arrive");
        assert_ne!(
            header.policy_version, 1_000_000,
            "forged weights got through"
        );
        real += 1;
    }
    assert!(real >= 1, "the watcher saw none of the learner's weights");
    let worker_log = worker.log();
    assert!(
        !worker_log.contains("forged stop") && !worker_log.contains("refused weights"),
        "a forged message reached the worker:\n{worker_log}"
    );
    let metrics = run.metrics();
    assert!(
        metrics
            .iter()
            .all(|m| m["charts/live_workers"].as_f64() == Some(1.0)),
        "only the certified worker took part"
    );
    router.kill();
}

/// docs/wire.md is enough to write a client: `ops/ppl_watch.py`, written from it alone with
/// Python's eclipse-zenoh, prints a running local training's metrics and fetches its latest
/// weights, which load as this project's policy.
#[test]
fn a_python_client_written_from_the_wire_document_watches_a_local_run() {
    if !integration::python_modules_available(
        "zenoh",
        "PPL_REQUIRE_PYTHON_ZENOH",
        "pip install eclipse-zenoh==1.10.2",
    ) {
        return;
    }
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let port = free_port();
    let run = TestRun::new("python_watch", "local_workers = 1", LEARNER);
    let listen = listen_on(port);
    let mut learner = run.spawn(
        "learner",
        &[
            "train",
            "--local",
            "--max-iterations",
            "100000",
            "--set",
            &listen,
        ],
    );
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../ops/ppl_watch.py");
    let weights_out = run.dir.join("watched.safetensors");
    let output = std::process::Command::new("python3")
        .arg(&script)
        .args(["--run", &run.name, "--connect", &endpoint(port)])
        .args(["--iterations", "3", "--timeout-s", "200", "--weights-out"])
        .arg(&weights_out)
        .output()
        .expect("python3 runs ops/ppl_watch.py");
    learner.kill();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "ppl_watch.py failed:\n{stdout}\n{}\nlearner:\n{}",
        String::from_utf8_lossy(&output.stderr),
        learner.log()
    );
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|line| serde_json::from_str(line).expect("one JSON object per line"))
        .collect();
    assert_eq!(
        lines.len(),
        4,
        "three metrics lines and the weights: {stdout}"
    );
    let iterations: Vec<f64> = lines[..3]
        .iter()
        .map(|line| line["iteration"].as_f64().expect("iteration"))
        .collect();
    assert!(
        iterations.windows(2).all(|pair| pair[1] > pair[0]),
        "{iterations:?}"
    );
    for line in &lines[..3] {
        assert!(
            line["tracking_lin_vel"]
                .as_f64()
                .is_some_and(|t| (0.0..=1.0).contains(&t)),
            "{line}"
        );
    }
    let weights = &lines[3]["weights"];
    assert_eq!(weights["contents"], "policy", "{weights}");
    assert!(
        weights["tensors"].as_u64().is_some_and(|n| n > 0),
        "{weights}"
    );
    let bytes = std::fs::read(&weights_out).expect("the saved weights");
    let networks =
        common::nn::PolicyNetworks::from_safetensors(&bytes).expect("the fetched weights load");
    drop(networks);
}
