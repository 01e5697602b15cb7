//! Deploy against the simulated Go2 over the real Zenoh bus on loopback (SPEC §7, issue 7):
//! sim-robot and deploy run as threads of this process, each with its own Zenoh session
//! (peer mode, explicit TCP endpoints, no multicast), and a third session watches the
//! robot's keys and plays the operator.
//!
//! The policy is a small network with random weights whose actor output layer is zero: it
//! always acts 0, so its targets are the default pose — a standing policy that still runs the
//! whole estimator + actor path every 20 ms.

use actor_worker::sim_robot::{self, SimRobotCounters, SimRobotOptions};
use common::config::{BusConfig, NetworkConfig};
use common::keys::RobotKeys;
use common::layout::{NUM_JOINTS, NUM_LEGS};
use common::nn::PolicyNetworks;
use common::unitree::{LowCmd, LowState};
use deploy::run::{DeployOptions, DeployReport, DeployRunConfig};
use deploy::safety::{ControlMode, DampingCause, SafetyEventKind};
use deploy::weights::WeightsSigningKey;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// How long the simulated robot runs (s); deploy runs a little longer to see it die.
const SIM_DURATION_S: f64 = 6.0;
const DEPLOY_DURATION_S: f64 = 6.6;
/// When the operator offers bad weights, then good new weights (s after start).
const BAD_WEIGHTS_AT_S: f64 = 3.5;
const HOT_SWAP_AT_S: f64 = 4.0;

/// Random networks whose actor output layer is zero (action 0: stand at the default pose).
fn standing_policy(seed: u64) -> PolicyNetworks {
    deploy::bench::standing_policy_networks(&NetworkConfig::small(), seed)
}

/// The longest interval between consecutive times (s).
fn largest_gap_s(times: &[f64]) -> f64 {
    largest_gap(times).0
}

/// The longest interval between consecutive times and the time it starts at (s).
fn largest_gap(times: &[f64]) -> (f64, f64) {
    times
        .windows(2)
        .map(|w| (w[1] - w[0], w[0]))
        .fold(
            (0.0, 0.0),
            |best, gap| if gap.0 > best.0 { gap } else { best },
        )
}

/// The `quantile` (0–1) of the intervals between consecutive times (s); 0 for fewer than two.
fn gap_percentile_s(times: &[f64], quantile: f64) -> f64 {
    let mut gaps: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    if gaps.is_empty() {
        return 0.0;
    }
    gaps.sort_by(f64::total_cmp);
    let index = ((gaps.len() - 1) as f64 * quantile).round() as usize;
    gaps[index]
}

/// Arrival times (s since the test's start) of samples on one key, with their payloads.
type Arrivals = Arc<Mutex<Vec<(f64, Vec<u8>)>>>;

/// The tests of this file measure real-time behaviour: run them one at a time.
static SEQUENTIAL: Mutex<()> = Mutex::new(());

fn deploy_config(keys: &RobotKeys, endpoint: &str, key: &WeightsSigningKey) -> DeployRunConfig {
    let mut config = DeployRunConfig {
        bus: BusConfig::peer(
            vec!["tcp/127.0.0.1:0".to_owned()],
            vec![endpoint.to_owned()],
        ),
        network: Some(NetworkConfig::small()),
        ..DeployRunConfig::default()
    };
    config.robot.name = keys.robot().to_owned();
    config.robot.scope = keys.scope().to_owned();
    config.robot.record_dir = std::env::temp_dir()
        .join(format!("ppl-deploy-records-{}", std::process::id()))
        .display()
        .to_string();
    config.deploy.trusted_weights_public_keys = vec![key.verifying_key().to_hex()];
    config
}

/// What one run of sim-robot + deploy + operator recorded.
struct Scenario {
    sim_counters: SimRobotCounters,
    report: DeployReport,
    /// `LowState_` arrivals at the observer (test clock, s).
    low_states: Vec<(f64, Vec<u8>)>,
    /// Deploy's `LowCmd_` arrivals at the observer (test clock, s).
    low_cmds: Vec<(f64, Vec<u8>)>,
}

/// Runs sim-robot and deploy on loopback with the operator's script (see the constants).
fn run_scenario() -> Scenario {
    let port = integration::free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let keys = RobotKeys::new("go2-test", "sim").expect("keys");
    let signing_key = WeightsSigningKey::from_seed(&[42; 32]);
    let start = Instant::now();

    // The simulated Go2 listens; everyone else connects to it.
    let mut sim_options = SimRobotOptions::new(
        BusConfig::peer(vec![endpoint.clone()], vec![]),
        keys.clone(),
    );
    sim_options.duration_s = Some(SIM_DURATION_S);
    let sim_thread = std::thread::spawn(move || sim_robot::run(sim_options));

    // The observer/operator session: records LowState_ and LowCmd_ arrivals.
    let observer = zenoh::open(
        zenoh::Config::from_json5(
            &BusConfig::peer(vec!["tcp/127.0.0.1:0".to_owned()], vec![endpoint.clone()])
                .zenoh_config_json(&[]),
        )
        .expect("config"),
    )
    .wait()
    .expect("observer session");
    let record = |key: String| -> (Arrivals, _) {
        let arrivals: Arrivals = Arc::default();
        let sink = Arc::clone(&arrivals);
        let subscriber = observer
            .declare_subscriber(key)
            .callback(move |sample| {
                let time_s = start.elapsed().as_secs_f64();
                if let Ok(mut sink) = sink.lock() {
                    sink.push((time_s, sample.payload().to_bytes().into_owned()));
                }
            })
            .wait()
            .expect("subscriber");
        (arrivals, subscriber)
    };
    let (low_states, _low_state_subscriber) = record(keys.low_state());
    let (low_cmds, _low_cmd_subscriber) = record(keys.low_cmd());

    // Deploy, started with signed version 1.
    let config = deploy_config(&keys, &endpoint, &signing_key);
    let version_1 = signing_key
        .sign(1, standing_policy(1).to_safetensors().expect("serialise"))
        .to_bytes();
    let deploy_options = DeployOptions {
        config,
        initial_weights: Some(version_1),
        duration_s: Some(DEPLOY_DURATION_S),
        stop: Arc::new(AtomicBool::new(false)),
    };
    let deploy_thread = std::thread::spawn(move || deploy::run::run(deploy_options));

    // The operator: a LowCmd_ with a broken CRC straight at the robot, then unsigned and
    // wrong-key weights, then a signed version 2 (hot swap) on deploy's weights key.
    let sleep_until = |time_s: f64| {
        let target = start + Duration::from_secs_f64(time_s);
        if let Some(wait) = target.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    };
    sleep_until(BAD_WEIGHTS_AT_S);
    let mut forged = LowCmd::go2_initial();
    forged.motor_cmd[0].kp = 100.0; // CRC left as go2_initial's
    let forged = forged.to_cdr();
    observer
        .put(keys.low_cmd(), forged.clone())
        .wait()
        .expect("put");
    let version_2_safetensors = standing_policy(2).to_safetensors().expect("serialise");
    observer
        .put(keys.weights(), version_2_safetensors.clone())
        .wait()
        .expect("put");
    let stranger = WeightsSigningKey::from_seed(&[9; 32]);
    observer
        .put(
            keys.weights(),
            stranger.sign(2, version_2_safetensors.clone()).to_bytes(),
        )
        .wait()
        .expect("put");
    sleep_until(HOT_SWAP_AT_S);
    observer
        .put(
            keys.weights(),
            signing_key.sign(2, version_2_safetensors).to_bytes(),
        )
        .wait()
        .expect("put");

    let sim_counters = sim_thread
        .join()
        .expect("sim thread")
        .expect("sim-robot ran");
    let report = deploy_thread
        .join()
        .expect("deploy thread")
        .expect("deploy ran");
    std::thread::sleep(Duration::from_millis(50));
    let low_states = low_states.lock().expect("lock").clone();
    // Deploy's commands (the observer also hears its own forged one).
    let low_cmds: Vec<(f64, Vec<u8>)> = low_cmds
        .lock()
        .expect("lock")
        .iter()
        .filter(|(_, payload)| *payload != forged)
        .cloned()
        .collect();
    println!("sim-robot {sim_counters:?}");
    println!(
        "deploy: ticks {} (without state {}), policy steps {}, link {:?}",
        report.ticks, report.ticks_without_state, report.policy_steps, report.link
    );
    for event in &report.events {
        println!("  {event}");
    }
    Scenario {
        sim_counters,
        report,
        low_states,
        low_cmds,
    }
}

/// A gap this long in the robot's own state stream means the machine stalled the simulated
/// robot (not deploy's doing): deploy then rightly damps, and the run proves nothing else.
const MACHINE_STALL_S: f64 = 0.04;
/// Runs of the scenario allowed for machine stalls.
const MAX_ATTEMPTS: usize = 3;

#[test]
fn deploy_drives_the_simulated_go2_over_the_bus() {
    let _sequential = SEQUENTIAL
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    for attempt in 1..=MAX_ATTEMPTS {
        let scenario = run_scenario();
        let first_command_s = scenario.low_cmds.first().map_or(0.0, |(t, _)| *t);
        let state_times: Vec<f64> = scenario
            .low_states
            .iter()
            .map(|(t, _)| *t)
            .filter(|t| *t > first_command_s)
            .collect();
        let stall_s = largest_gap_s(&state_times);
        if stall_s > MACHINE_STALL_S && attempt < MAX_ATTEMPTS {
            println!(
                "attempt {attempt}: the machine stalled the simulated robot for {:.0} ms; again",
                stall_s * 1e3
            );
            continue;
        }
        check_scenario(scenario);
        return;
    }
}

/// The assertions on one recorded run.
fn check_scenario(scenario: Scenario) {
    let Scenario {
        sim_counters,
        report,
        low_states,
        low_cmds,
    } = scenario;
    // The simulated robot ran in real time at 200 Hz and took deploy's commands.
    let sim_steps_expected = SIM_DURATION_S * 200.0;
    assert!(
        (sim_counters.steps as f64 - sim_steps_expected).abs() < 0.03 * sim_steps_expected,
        "{} physics steps in {SIM_DURATION_S} s",
        sim_counters.steps
    );
    assert!(
        sim_counters.low_cmd_applied as f64
            > 0.8 * report.link.low_cmds_published as f64 - 0.5 * 200.0,
        "sim-robot applied {} of {} commands",
        sim_counters.low_cmd_applied,
        report.link.low_cmds_published
    );
    assert_eq!(sim_counters.low_cmd_malformed, 0);
    assert_eq!(
        sim_counters.low_cmd_bad_crc, 1,
        "the forged LowCmd_ is refused"
    );

    // Soft start, then the policy.
    let engaged_s = report
        .events
        .iter()
        .find(|e| e.kind == SafetyEventKind::PolicyEngaged)
        .map(|e| e.time_s)
        .expect("soft start completed");
    let soft_start_s = report
        .events
        .iter()
        .find(|e| e.kind == SafetyEventKind::SoftStartBegun)
        .map(|e| e.time_s)
        .expect("soft start begun");
    assert!(
        (engaged_s - soft_start_s - 2.0).abs() < 0.02,
        "soft start lasted {} s",
        engaged_s - soft_start_s
    );
    assert!(
        engaged_s < BAD_WEIGHTS_AT_S - 0.3,
        "policy engaged late ({engaged_s} s): the loop did not start in time"
    );

    // Bad weights refused, the good ones swapped in.
    assert_eq!(
        report.weights_refused.len(),
        2,
        "{:?}",
        report.weights_refused
    );
    assert!(report.weights_refused[0].contains("unsigned"));
    assert!(report.weights_refused[1].contains("does not verify"));
    assert_eq!(report.weights_accepted, 2);
    assert_eq!(report.final_policy_version, Some(2));
    let swapped_s = report
        .events
        .iter()
        .find(|e| {
            e.kind
                == SafetyEventKind::PolicySwapped {
                    from_version: 1,
                    to_version: 2,
                }
        })
        .map(|e| e.time_s)
        .expect("hot swap recorded");

    // The watchdog: the sim stopped, damping within 50 ms of its last state.
    let stale = report
        .events
        .iter()
        .find(|e| matches!(e.kind, SafetyEventKind::StaleState { .. }))
        .expect("watchdog fired");
    let SafetyEventKind::StaleState { age_s } = stale.kind else {
        unreachable!()
    };
    assert!(
        age_s > 0.05 && age_s < 0.05 + 0.015,
        "watchdog fired {age_s} s after the last state"
    );
    assert_eq!(
        report
            .events
            .iter()
            .filter(|e| matches!(e.kind, SafetyEventKind::StaleState { .. }))
            .count(),
        1,
        "the watchdog fired only when the robot stopped"
    );
    assert_eq!(
        report.final_mode,
        Some(ControlMode::Damping(DampingCause::StaleState))
    );
    assert!(engaged_s < swapped_s && swapped_s < stale.time_s);
    // Seen from the bus: the first damping command after the last state.
    // (Times below are the test's clock; deploy's events are on deploy's own clock.)
    let last_state_s = low_states.last().expect("states").0;
    assert!(
        last_state_s > SIM_DURATION_S - 0.05,
        "the robot's states stopped early, at {last_state_s} s"
    );
    let first_damping_s = low_cmds
        .iter()
        .filter(|(t, _)| *t > last_state_s)
        .find(|(_, payload)| {
            let command = LowCmd::from_cdr(payload).expect("deploy's LowCmd_ decodes");
            command.motor_cmd[..NUM_JOINTS]
                .iter()
                .all(|m| m.kp == 0.0 && m.kd > 0.0)
        })
        .map(|(t, _)| *t)
        .expect("damping commands after the last state");
    assert!(
        first_damping_s - last_state_s < 0.05 + 0.02,
        "damping {} ms after the last state on the bus",
        (first_damping_s - last_state_s) * 1e3
    );

    // Command flow in policy mode: one LowCmd_ per state (200 Hz), a policy step every
    // 20 ms (50 Hz), no gap around the hot swap.
    let engaged_on_bus_s = low_cmds
        .iter()
        .find(|(_, payload)| {
            LowCmd::from_cdr(payload)
                .is_ok_and(|c| c.motor_cmd[..NUM_JOINTS].iter().all(|m| m.kp == 20.0))
        })
        .map(|(t, _)| *t)
        .expect("commands with the policy's gains");
    let window = (engaged_on_bus_s + 0.1, last_state_s - 0.1);
    let in_window = |t: f64| t > window.0 && t < window.1;
    let policy_cmds: Vec<(f64, LowCmd)> = low_cmds
        .iter()
        .filter(|(t, _)| in_window(*t))
        .map(|(t, payload)| (*t, LowCmd::from_cdr(payload).expect("decodes")))
        .collect();
    let rate_hz = policy_cmds.len() as f64 / (window.1 - window.0);
    assert!(
        (rate_hz - 200.0).abs() < 20.0,
        "LowCmd_ at {rate_hz:.1} Hz in policy mode"
    );
    for (t, command) in &policy_cmds {
        assert_eq!(command.verify_crc(), Ok(()), "at {t} s");
        for m in &command.motor_cmd[..NUM_JOINTS] {
            assert_eq!((m.kp, m.kd), (20.0, 0.5), "policy gains at {t} s");
        }
    }
    // Deploy follows the robot: the command stream keeps the state stream's rhythm, the
    // hot swap included. On a loaded 2-core CI machine the scheduler can hold any of the
    // test's threads (simulator, deploy, bus) for 10–20 ms now and then (the deploy
    // benchmark's worst jitter is 20 ms), so one such hold is tolerated in the largest gap;
    // a deploy that regularly lags fails the 99th percentile, one that blocks for longer
    // (a synchronous reload, a lock) fails the largest gap.
    let command_times: Vec<f64> = policy_cmds.iter().map(|(t, _)| *t).collect();
    let state_times: Vec<f64> = low_states
        .iter()
        .map(|(t, _)| *t)
        .filter(|t| in_window(*t))
        .collect();
    let ((command_gap_s, command_gap_at_s), state_gap_s) =
        (largest_gap(&command_times), largest_gap_s(&state_times));
    assert!(
        command_gap_s < state_gap_s.max(0.005) + 0.025,
        "a {:.1} ms gap in the command stream from {command_gap_at_s:.3} s (states: {:.1} ms; \
         hot swap at {HOT_SWAP_AT_S} s)",
        command_gap_s * 1e3,
        state_gap_s * 1e3
    );
    let (command_p99_s, state_p99_s) = (
        gap_percentile_s(&command_times, 0.99),
        gap_percentile_s(&state_times, 0.99),
    );
    // Commands follow the states they answer: their 99th-percentile interval stays within
    // 2.5 ms and a quarter of the states' own. On a loaded two-core machine the simulated
    // robot's stream itself jitters (its p99 was 17 ms on a slow processor) and the deploy
    // process, scheduled behind it, adds a part of that jitter again.
    assert!(
        command_p99_s < state_p99_s.max(0.005) * 1.25 + 0.0025,
        "99th percentile of command intervals {:.1} ms (states: {:.1} ms)",
        command_p99_s * 1e3,
        state_p99_s * 1e3
    );
    assert!(
        in_window(HOT_SWAP_AT_S),
        "the hot swap is inside {window:?}"
    );
    // Deploy's own record of the run: every state it acted on, every command it sent, the
    // policy steps and the events, readable by the mcap reader.
    let recording = report.recording.as_ref().expect("the run was recorded");
    assert_eq!(recording.dropped, 0, "records dropped");
    let bytes = std::fs::read(&recording.path).expect("the record file");
    let mut per_topic = std::collections::BTreeMap::<String, u64>::new();
    for message in mcap::MessageStream::new(&bytes).expect("an MCAP file") {
        let message = message.expect("a complete message");
        *per_topic.entry(message.channel.topic.clone()).or_default() += 1;
    }
    assert_eq!(per_topic.get("/deploy/command"), Some(&report.ticks));
    assert_eq!(
        per_topic.get("/deploy/state"),
        Some(&(report.ticks - report.ticks_without_state))
    );
    assert_eq!(per_topic.get("/deploy/policy"), Some(&report.policy_steps));
    assert_eq!(
        per_topic.get("/deploy/events").copied().unwrap_or(0),
        report.events.len() as u64
    );
    std::fs::remove_file(&recording.path).ok();
    let policy_duration_s = stale.time_s - engaged_s;
    let expected_steps = policy_duration_s * 50.0;
    assert!(
        (report.policy_steps as f64 - expected_steps).abs() < 0.03 * expected_steps + 2.0,
        "{} policy steps in {policy_duration_s:.2} s of policy mode",
        report.policy_steps
    );

    // The standing policy kept the robot up, as its own LowState_ reports: level, the
    // weight on its four feet.
    let (_, last_state) = low_states
        .iter()
        .rev()
        .find(|(t, _)| *t < window.1)
        .expect("a state in policy mode");
    let state = LowState::from_cdr(last_state).expect("state decodes");
    assert_eq!(state.verify_crc(), Ok(()));
    let [w, x, y, _] = state.imu_state.quaternion;
    let tilt_rad = 2.0 * (x * x + y * y).sqrt().atan2(w.abs());
    assert!(tilt_rad < 0.1, "base tilted {tilt_rad} rad");
    let on_feet_n: f32 = state.foot_force.iter().map(|&f| f32::from(f)).sum();
    let go2_weight_n = actor_worker::sim::RobotDescription::go2().total_mass_kg()
        * actor_worker::sim::GRAVITY_M_S2;
    assert!(
        on_feet_n > 0.8 * go2_weight_n && state.foot_force.iter().all(|&f| f > 0),
        "foot forces {:?} N over {NUM_LEGS} legs",
        state.foot_force
    );
}

/// Without a robot, deploy waits in damping; the e-stop key latches it, velocity commands
/// are taken (and malformed ones refused), and damping commands keep flowing on the idle
/// timer (100 Hz).
#[test]
fn emergency_stop_and_velocity_commands_over_the_bus() {
    let _sequential = SEQUENTIAL
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    let port = integration::free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let keys = RobotKeys::new("go2-estop", "").expect("keys");
    let signing_key = WeightsSigningKey::from_seed(&[43; 32]);
    let operator = zenoh::open(
        zenoh::Config::from_json5(
            &BusConfig::peer(vec![endpoint.clone()], vec![]).zenoh_config_json(&[]),
        )
        .expect("config"),
    )
    .wait()
    .expect("operator session");
    let (low_cmds, _subscriber) = {
        let arrivals: Arrivals = Arc::default();
        let sink = Arc::clone(&arrivals);
        let start = Instant::now();
        let subscriber = operator
            .declare_subscriber(keys.low_cmd())
            .callback(move |sample| {
                if let Ok(mut sink) = sink.lock() {
                    sink.push((
                        start.elapsed().as_secs_f64(),
                        sample.payload().to_bytes().into_owned(),
                    ));
                }
            })
            .wait()
            .expect("subscriber");
        (arrivals, subscriber)
    };
    let options = DeployOptions {
        config: deploy_config(&keys, &endpoint, &signing_key),
        initial_weights: Some(
            signing_key
                .sign(1, standing_policy(3).to_safetensors().expect("serialise"))
                .to_bytes(),
        ),
        duration_s: Some(2.0),
        stop: Arc::new(AtomicBool::new(false)),
    };
    let deploy_thread = std::thread::spawn(move || deploy::run::run(options));
    std::thread::sleep(Duration::from_millis(1000));
    let command = deploy::VelocityCommand {
        lin_vel_x_m_s: 0.5,
        lin_vel_y_m_s: 0.0,
        ang_vel_z_rad_s: -0.2,
    };
    let put = |key: String, payload: Vec<u8>| operator.put(key, payload).wait().expect("put");
    put(
        keys.velocity_command(),
        deploy::link::encode_velocity_command(&command).to_vec(),
    );
    put(keys.velocity_command(), vec![0; 5]);
    put(keys.emergency_stop(), Vec::new());
    let report = deploy_thread
        .join()
        .expect("deploy thread")
        .expect("deploy ran");
    assert_eq!(report.link.velocity_commands, 1);
    assert_eq!(report.link.velocity_commands_refused, 1);
    assert_eq!(report.link.emergency_stops, 1);
    assert_eq!(
        report.final_mode,
        Some(ControlMode::Damping(DampingCause::EmergencyStop))
    );
    assert!(report
        .events
        .iter()
        .any(|e| e.kind == SafetyEventKind::EmergencyStop));
    assert_eq!(report.ticks, report.ticks_without_state);
    let low_cmds = low_cmds.lock().expect("lock").clone();
    let (first, last) = (low_cmds[0].0, low_cmds[low_cmds.len() - 1].0);
    let rate_hz = (low_cmds.len() - 1) as f64 / (last - first);
    assert!(
        (rate_hz - 100.0).abs() < 20.0,
        "damping commands at {rate_hz:.1} Hz"
    );
    for (_, payload) in &low_cmds {
        let command = LowCmd::from_cdr(payload).expect("decodes");
        assert_eq!(command.verify_crc(), Ok(()));
        assert!(command.motor_cmd[..NUM_JOINTS]
            .iter()
            .all(|m| m.kp == 0.0 && m.kd == 1.0));
    }
}
