//! Our recordings and the live view read with Foxglove's own libraries (issue 8: "an MCAP file
//! that Foxglove can open"): `ops/check_recordings.py` opens a training log, a 3D scene and a
//! deploy record with the `mcap` reader, decodes the raw Unitree CDR with `mcap-ros2-support`,
//! and subscribes to a live view over Foxglove's WebSocket protocol.
//!
//! Needs python3 with `mcap mcap-ros2-support websocket-client`; without them the test says it
//! skipped, unless `PPL_REQUIRE_FOXGLOVE_READERS=1` (set by `.ci/run`, which installs them).

use common::config::{NetworkConfig, RunConfig};
use common::live_view::LiveView;
use deploy::record::DeployRecorder;
use deploy::unitree::{LowCmd, LowState};
use learner::metrics::IterationRecord;
use learner::train_log::TrainLog;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

const SCRIPT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../ops/check_recordings.py");

/// Whether Foxglove's Python libraries are here; panics when they are required but missing.
fn readers_available() -> bool {
    integration::python_modules_available(
        "mcap, mcap_ros2, websocket",
        "PPL_REQUIRE_FOXGLOVE_READERS",
        "pip install mcap mcap-ros2-support websocket-client",
    )
}

/// The script's report, or a panic with its error output.
fn report(output: &Output) -> BTreeMap<String, BTreeMap<String, u64>> {
    assert!(
        output.status.success(),
        "check_recordings.py failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("the script prints one JSON object")
}

fn write_train_log(path: &Path) {
    let mut log = TrainLog::create(path, 0.0, None).expect("train log");
    for iteration in 1..=3 {
        let i = f64::from(iteration);
        log.append(&IterationRecord {
            values: BTreeMap::from([
                ("iteration".to_owned(), i),
                ("wall_s".to_owned(), 2.0 * i),
                ("tracking_lin_vel".to_owned(), 0.1 * i),
                ("losses/value_loss".to_owned(), 1.0 / i),
                ("curriculum/flat_tunnel_mean_level".to_owned(), i),
            ]),
        })
        .expect("append");
    }
    log.finish().expect("finish");
}

fn write_scene(path: &Path) {
    use actor_worker::offline::eval::{EvalDirection, EvalTerrain};
    use actor_worker::offline::scene::{record_scene, SceneOptions};
    let config = RunConfig {
        network: NetworkConfig::small(),
        ..RunConfig::default()
    };
    let networks = deploy::bench::standing_policy_networks(&config.network, 3);
    let options = SceneOptions {
        terrain: EvalTerrain::StairsTunnelUp,
        relative_height: 1.5,
        direction: EvalDirection::Left,
        duration_s: 0.4,
        speed_m_s: 0.5,
        seed: 2,
    };
    record_scene(
        &networks,
        &config,
        &actor_worker::sim::RobotDescription::go2(),
        &options,
        path,
        None,
    )
    .expect("scene");
}

/// A deploy record of `seconds` of 200 Hz raw traffic; with `live`, also served there.
fn write_deploy_record(path: &Path, seconds: f64, live: Option<std::sync::Arc<LiveView>>) {
    let mut recorder = DeployRecorder::start(path, 1_700_000_000_000_000_000, live).expect("start");
    let started = Instant::now();
    let mut state = LowState::default();
    let command = LowCmd::go2_initial();
    let mut tick = 0u32;
    while started.elapsed().as_secs_f64() < seconds || tick < 10 {
        tick += 1;
        state.tick = tick;
        recorder.record_raw(f64::from(tick) * 0.005, Some(&state), &command);
        std::thread::sleep(Duration::from_millis(5));
    }
    let summary = recorder.finish().expect("finish");
    assert_eq!(summary.dropped, 0);
}

fn scratch_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ppl-foxglove-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

#[test]
fn recordings_open_with_foxglove_readers() {
    if !readers_available() {
        return;
    }
    let dir = scratch_dir("files");
    let (train, scene, record) = (
        dir.join("train.mcap"),
        dir.join("scene.mcap"),
        dir.join("deploy.mcap"),
    );
    write_train_log(&train);
    write_scene(&scene);
    write_deploy_record(&record, 0.0, None);
    let output = Command::new("python3")
        .arg(SCRIPT)
        .args([&train, &scene, &record])
        .output()
        .expect("python3 runs");
    let counts = report(&output);
    let of = |path: &Path| &counts[&path.display().to_string()];
    assert_eq!(of(&train)["/train/progress"], 3);
    assert_eq!(of(&train)["/train/losses"], 3);
    assert_eq!(of(&train)["/train/curriculum"], 3);
    for topic in ["/scene/terrain", "/scene/robot", "/tf", "/robot/state"] {
        assert!(of(&scene)[topic] >= 1, "{topic}: {:?}", of(&scene));
    }
    // Every raw message decoded from its ros2msg schema.
    assert_eq!(of(&record)["/rt/lowstate"], of(&record)["/rt/lowcmd"]);
    assert!(of(&record)["/rt/lowstate"] >= 10);
    std::fs::remove_dir_all(&dir).ok();

    // A file cut short (a crash before the summary) is refused with a clear error.
    let dir = scratch_dir("cut");
    let (whole, cut) = (dir.join("whole.mcap"), dir.join("cut.mcap"));
    write_scene(&whole);
    let bytes = std::fs::read(&whole).expect("scene");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    let output = Command::new("python3")
        .arg(SCRIPT)
        .arg(&cut)
        .output()
        .expect("python3 runs");
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).starts_with("error:"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_live_view_streams_to_a_foxglove_protocol_client() {
    if !readers_available() {
        return;
    }
    let view = LiveView::start("127.0.0.1:0", "ppl-rs foxglove readers test").expect("starts");
    let url = format!("ws://127.0.0.1:{}", view.port());
    let client = std::thread::spawn(move || {
        Command::new("python3")
            .arg(SCRIPT)
            .args(["--live", &url, "--seconds", "4"])
            .output()
            .expect("python3 runs")
    });
    // Wait for the client, then stream 200 Hz deploy traffic to it for a while.
    let deadline = Instant::now() + Duration::from_secs(20);
    while view.client_count() == 0 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(view.client_count(), 1, "the client did not connect");
    let dir = scratch_dir("live");
    write_deploy_record(&dir.join("live.mcap"), 3.0, Some(view.clone()));
    let output = client.join().expect("client thread");
    let counts = report(&output);
    let live = &counts["live"];
    // Subscribing takes a moment; most of the 3 s of 200 Hz states arrive, decoded.
    assert!(live["/rt/lowstate"] > 200, "{live:?}");
    assert!(live["/rt/lowcmd"] > 200, "{live:?}");
    std::fs::remove_dir_all(&dir).ok();
}
