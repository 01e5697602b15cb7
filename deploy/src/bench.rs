//! `deploy bench`: what one control tick costs and how steady the control loop runs
//! (issue 7 §8, SPEC §7).
//!
//! - **Inference**: [`bench_inference`] runs the [`Controller`] on an injected 200 Hz clock
//!   with a synthetic standing state and times every tick that runs the estimator + actor
//!   (one policy step, one core: the inference path is sequential faer).
//! - **Control loop**: [`bench_control_loop`] starts the simulated Go2 (`actor_worker
//!   sim-robot`, a separate process) on loopback, runs [`crate::run::run`] against it with a
//!   standing policy of the same layout, and reads the loop timing from the report: the
//!   spread of the 20 ms policy period (jitter) and the time from a `LowState_` arriving to
//!   its `LowCmd_` being published.

use crate::controller::{Controller, VelocityCommand};
use crate::robot_io::RobotLowState;
use crate::run::{run, DeployOptions, DeployRunConfig};
use crate::weights::{PolicyStore, VerifiedPolicy, WeightsSigningKey};
use crate::DeployConfig;
use anyhow::Context;
use common::config::{BusConfig, NetworkConfig};
use common::layout::{NUM_JOINTS, POLICY_DT_S};
use common::nn::{Network, PolicyNetworks, PplNetworks};
use rand::SeedableRng;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Instant;

/// The signing seed of the bench's own throw-away key (trusted only by the bench's store).
const BENCH_KEY_SEED: [u8; 32] = [0x42; 32];

/// The controller's tick period against the Go2's 200 Hz `LowState_` (s).
const TICK_PERIOD_S: f64 = 0.005;

/// A policy period longer than this counts as a missed policy step (s): 1.5 periods.
const MISSED_STEP_PERIOD_S: f64 = 1.5 * POLICY_DT_S as f64;

/// Percentiles of a set of durations, in microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    /// Median.
    pub p50_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// Largest.
    pub max_us: f64,
    /// How many values.
    pub samples: usize,
}

impl Percentiles {
    /// Percentiles of `values_s` (seconds); `None` when empty.
    pub fn of_seconds(values_s: &[f64]) -> Option<Self> {
        if values_s.is_empty() {
            return None;
        }
        let mut sorted = values_s.to_vec();
        sorted.sort_by(f64::total_cmp);
        // Nearest rank: the smallest value with at least q of the values at or below it.
        let rank = |q: f64| {
            let index = (q * sorted.len() as f64).ceil() as usize;
            sorted[index.clamp(1, sorted.len()) - 1] * 1e6
        };
        Some(Self {
            p50_us: rank(0.50),
            p99_us: rank(0.99),
            max_us: sorted[sorted.len() - 1] * 1e6,
            samples: sorted.len(),
        })
    }
}

/// Random networks of `layout` whose actor output layer is zero: the action is always 0, so
/// the joint targets are the default pose (a standing policy), while every tick still runs
/// the whole estimator + actor.
pub fn standing_policy_networks(layout: &NetworkConfig, seed: u64) -> PolicyNetworks {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut networks = PplNetworks::<f32>::new(layout, 1.0, &mut rng);
    let network_layout = networks.layout().clone();
    let actor = network_layout.range(Network::Actor);
    let shape = network_layout.shape(Network::Actor).clone();
    let last = shape.num_layers() - 1;
    let parameters = &mut networks.parameters_mut()[actor];
    for range in [shape.weight_range(last), shape.bias_range(last)] {
        parameters[range].iter_mut().for_each(|p| *p = 0.0);
    }
    networks.to_policy_networks(None)
}

/// The bench's signing key (a fixed throw-away seed).
fn bench_signing_key() -> WeightsSigningKey {
    WeightsSigningKey::from_seed(&BENCH_KEY_SEED)
}

/// `networks` signed as version 1 by the bench key.
fn bench_envelope(networks: &PolicyNetworks) -> anyhow::Result<Vec<u8>> {
    let safetensors = networks
        .to_safetensors()
        .context("serialising the bench policy")?;
    Ok(bench_signing_key().sign(1, safetensors).to_bytes())
}

/// The bench policy, verified as deploy verifies any weights.
fn bench_policy(layout: &NetworkConfig) -> anyhow::Result<Arc<VerifiedPolicy>> {
    let envelope = bench_envelope(&standing_policy_networks(layout, 1))?;
    let store = PolicyStore::new(
        vec![bench_signing_key().verifying_key()],
        Some(layout.clone()),
        2,
    );
    Ok(Arc::new(
        store
            .verify(&envelope)
            .context("verifying the bench policy")?,
    ))
}

/// A standing Go2 at the default pose, level, at rest.
fn standing_state(config: &DeployConfig) -> RobotLowState {
    RobotLowState {
        joint_pos_rad: config.default_joint_pos_rad,
        joint_vel_rad_s: [0.0; NUM_JOINTS],
        imu_quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
        imu_gyroscope_rad_s: [0.0; 3],
    }
}

/// Times `policy_steps` controller ticks that run a policy step (after `warmup_steps`
/// untimed ones), on an injected 200 Hz clock.
///
/// # Errors
/// When the bench policy cannot be built or the default deploy config does not validate.
pub fn bench_inference(
    layout: &NetworkConfig,
    warmup_steps: usize,
    policy_steps: usize,
) -> anyhow::Result<Percentiles> {
    let config = DeployConfig::default();
    let state = standing_state(&config);
    let mut controller = Controller::new(config, bench_policy(layout)?)?;
    let command = VelocityCommand {
        lin_vel_x_m_s: 0.5,
        ..VelocityCommand::ZERO
    };
    let mut durations_s = Vec::with_capacity(policy_steps);
    let mut done = 0;
    let mut tick = 0u64;
    // Soft start first (no policy steps), then 1 tick in 4 runs the networks.
    let max_ticks = 4 * (warmup_steps + policy_steps) as u64 + 10_000;
    while durations_s.len() < policy_steps {
        anyhow::ensure!(
            tick < max_ticks,
            "the controller ran only {done} policy steps in {tick} ticks (mode {:?})",
            controller.mode()
        );
        let time_s = tick as f64 * TICK_PERIOD_S;
        tick += 1;
        let start = Instant::now();
        let out = controller.tick(time_s, Some(&state), command);
        let elapsed_s = start.elapsed().as_secs_f64();
        std::hint::black_box(&out);
        if out.policy_step.is_some() {
            done += 1;
            if done > warmup_steps {
                durations_s.push(elapsed_s);
            }
        }
    }
    Percentiles::of_seconds(&durations_s).context("no policy steps timed")
}

/// Control-loop timing against the simulated Go2.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ControlLoopFigures {
    /// Mean policy period (ms); 20 ms nominal.
    pub control_period_ms_mean: f64,
    /// |period − 20 ms| of each policy step.
    pub control_jitter: Percentiles,
    /// `LowState_` received → its `LowCmd_` published.
    pub state_to_command: Percentiles,
    /// Policy steps in the measured window.
    pub policy_steps: usize,
    /// Policy periods longer than 1.5 × 20 ms.
    pub missed_policy_steps: usize,
}

/// Kills the simulated robot when the bench ends, however it ends.
struct ChildGuard(Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Where `actor_worker` is when not given: beside this executable (`target/release/`).
pub fn default_sim_robot_executable() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let candidate = exe.with_file_name(format!("actor_worker{}", std::env::consts::EXE_SUFFIX));
    candidate.is_file().then_some(candidate)
}

/// Runs deploy against `actor_worker sim-robot` (the `sim_robot_executable`) on loopback for
/// `measure_s` seconds of policy control after the soft start, and returns its timing.
///
/// # Errors
/// When sim-robot cannot start, deploy fails, or deploy never reaches policy control.
pub fn bench_control_loop(
    layout: &NetworkConfig,
    sim_robot_executable: &Path,
    measure_s: f64,
) -> anyhow::Result<ControlLoopFigures> {
    let port = common::bus::free_loopback_port().context("finding a free loopback port")?;
    let robot = format!("bench-{}", std::process::id());
    let mut config = DeployRunConfig {
        bus: BusConfig::peer(vec![format!("tcp/127.0.0.1:{port}")], Vec::new()),
        network: Some(layout.clone()),
        ..DeployRunConfig::default()
    };
    config.robot.name.clone_from(&robot);
    // The loop alone, as the figures in BENCHMARKS.md were measured: no run record.
    config.robot.record_dir.clear();
    config.deploy.trusted_weights_public_keys = vec![bench_signing_key().verifying_key().to_hex()];
    // Soft start, then a settling second, then the measured window.
    let settle_s = config.deploy.soft_start_duration_s + 1.0;
    let duration_s = settle_s + measure_s;
    let child = Command::new(sim_robot_executable)
        .args([
            "sim-robot",
            "--robot",
            &robot,
            "--connect",
            &format!("tcp/127.0.0.1:{port}"),
            "--duration-s",
            &format!("{}", duration_s + 5.0),
        ])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("starting {}", sim_robot_executable.display()))?;
    let _sim_robot = ChildGuard(child);
    let envelope = bench_envelope(&standing_policy_networks(layout, 1))?;
    let report = run(DeployOptions {
        config,
        initial_weights: Some(envelope),
        duration_s: Some(duration_s),
        stop: Arc::new(AtomicBool::new(false)),
    })?;
    let timing = &report.timing;
    let first_measured = timing
        .policy_step_times_s
        .iter()
        .position(|&t| t >= settle_s)
        .context("deploy ran no policy step against sim-robot (did it connect?)")?;
    let steps = &timing.policy_step_times_s[first_measured..];
    let periods_s: Vec<f64> = steps.windows(2).map(|w| w[1] - w[0]).collect();
    anyhow::ensure!(
        !periods_s.is_empty(),
        "too few policy steps against sim-robot ({})",
        steps.len()
    );
    let nominal_s = f64::from(POLICY_DT_S);
    let jitter_s: Vec<f64> = periods_s.iter().map(|p| (p - nominal_s).abs()).collect();
    let state_to_command_s: Vec<f64> = timing
        .ticks
        .iter()
        .filter(|tick| tick.time_s >= settle_s)
        .map(|tick| tick.state_to_command_s)
        .collect();
    Ok(ControlLoopFigures {
        control_period_ms_mean: 1e3 * periods_s.iter().sum::<f64>() / periods_s.len() as f64,
        control_jitter: Percentiles::of_seconds(&jitter_s).context("no periods")?,
        state_to_command: Percentiles::of_seconds(&state_to_command_s)
            .context("no ticks with a state")?,
        policy_steps: steps.len(),
        missed_policy_steps: periods_s
            .iter()
            .filter(|&&p| p > MISSED_STEP_PERIOD_S)
            .count(),
    })
}

/// Which network layout to time.
pub fn bench_layout(name: &str) -> anyhow::Result<NetworkConfig> {
    match name {
        "paper" => Ok(NetworkConfig::paper()),
        "default" => Ok(NetworkConfig::default()),
        other => anyhow::bail!("unknown network layout `{other}` (expected `paper` or `default`)"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_use_the_nearest_rank() {
        let values: Vec<f64> = (1..=100).map(|v| f64::from(v) * 1e-6).collect();
        let p = Percentiles::of_seconds(&values).expect("values");
        assert!((p.p50_us - 50.0).abs() < 1e-9, "{p:?}");
        assert!((p.p99_us - 99.0).abs() < 1e-9, "{p:?}");
        assert!((p.max_us - 100.0).abs() < 1e-9, "{p:?}");
        assert_eq!(p.samples, 100);
        assert!(Percentiles::of_seconds(&[]).is_none());
        let one = Percentiles::of_seconds(&[2e-6]).expect("one");
        assert!((one.p50_us - 2.0).abs() < 1e-9 && (one.p99_us - 2.0).abs() < 1e-9);
    }

    #[test]
    fn inference_bench_times_policy_steps_of_a_standing_policy() {
        let layout = NetworkConfig::small();
        let p = bench_inference(&layout, 5, 20).expect("bench runs");
        assert_eq!(p.samples, 20);
        assert!(p.p50_us > 0.0 && p.p50_us <= p.p99_us && p.p99_us <= p.max_us);
        // The policy stands: its action is exactly zero.
        let networks = standing_policy_networks(&layout, 3);
        let mut workspace = common::nn::PolicyWorkspace::new(&networks, 1);
        let (action, _) = networks.act_deterministic(
            &[0.1; common::layout::HISTORY_DIM],
            &[0.1; common::layout::PROPRIO_DIM],
            &[0.5, 0.0, 0.0],
            &mut workspace,
        );
        assert!(action.iter().all(|&a| a == 0.0), "{action:?}");
    }

    #[test]
    fn unknown_layout_names_are_refused() {
        assert_eq!(
            bench_layout("paper").expect("paper"),
            NetworkConfig::paper()
        );
        let error = bench_layout("papr").expect_err("unknown");
        assert!(error.to_string().contains("papr"), "{error}");
    }
}
