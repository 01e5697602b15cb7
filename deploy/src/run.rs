//! The deploy process: the [`Controller`] on a real clock, fed by the [`DeployLink`].
//!
//! The loop ticks the controller on every `LowState_` that arrives, on an idle timer when
//! none has (so damping commands keep flowing and the watchdog acts without states), and
//! exactly when the watchdog is due (so a dead state stream is caught within the timeout,
//! not a timer period later). Each tick publishes one `LowCmd_`. Between ticks it takes the
//! e-stop, velocity commands and signed weights from the bus; accepted weights are swapped
//! in between two ticks.
//!
//! Until a policy is accepted (from `--weights FILE` at start, or from the weights key)
//! nothing is published: the robot stays in whatever mode it is in.
//!
//! # On a real Go2
//! 1. **Bridge.** Run `zenoh-bridge-dds` where it sees the robot's DDS traffic (on the Go2's
//!    Jetson, or a PC on its 192.168.123.x Ethernet, DDS domain 0, bound to that interface),
//!    listening for deploy, e.g. `zenoh-bridge-dds -l tcp/0.0.0.0:7447 [--scope go2]`. It
//!    publishes the DDS topic `rt/lowstate` on the key `rt/lowstate` (raw CDR) and writes
//!    Zenoh puts on `rt/lowcmd` to the DDS topic. Point `[bus] connect` at it and set
//!    `[robot] scope` to its `--scope`.
//! 2. **Release sport mode.** Unitree's high-level controller also commands the motors;
//!    switch it off first (the Unitree app's service switch, or the SDK's motion switcher
//!    `ReleaseMode`), else two controllers fight over `rt/lowcmd`.
//! 3. **Safe first start.** Robot on a gantry or lying down, clear of people; sign the
//!    weights (`deploy sign`), trust the key in `[deploy]`, start with `--weights`. Deploy
//!    damps until the first state, soft-starts to the default pose over 2 s, then runs the
//!    policy. Any sample on `ppl/deploy/<robot>/estop` latches damping; losing the state
//!    stream for 50 ms does too. Start with zero velocity commands.

use crate::config::DeployConfig;
use crate::controller::{Controller, VelocityCommand};
use crate::link::{DeployLink, DeployLinkCounters};
use crate::record::{DeployRecorder, RecordingSummary};
use crate::safety::{ControlMode, SafetyEvent};
use crate::unitree::{LowCmd, LowCmdExt, LowStateExt, WirelessRemote, WirelessRemoteExt};
use crate::weights::{OfferOutcome, PolicyStore};
use anyhow::Context;
use common::bus::open_session;
use common::config::{BusConfig, NetworkConfig};
use common::keys::RobotKeys;
use common::live_view::LiveView;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Where velocity commands come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VelocitySource {
    /// The velocity-command key (`ppl/deploy/<robot>/cmd_vel`).
    Bus,
    /// The Go2 wireless remote's sticks, read from `LowState_.wireless_remote`.
    Remote,
}

/// The robot side of `deploy.toml`: which robot, which keys, how the loop is timed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotLinkConfig {
    /// Robot name in deploy's keys (`ppl/deploy/<name>/…`). Default `go2`.
    pub name: String,
    /// zenoh-bridge-dds scope the robot's topics are behind (`--scope`); empty for none.
    /// Default empty.
    pub scope: String,
    /// A tick runs when no state has arrived for this long (s). Default 0.01: damping
    /// commands keep flowing at 100 Hz without states; with states, ticks follow them.
    pub idle_tick_period_s: f64,
    /// A velocity command older than this reads zero (s). Default 0.5.
    pub velocity_command_timeout_s: f64,
    /// Velocity command source. Default `bus`.
    pub velocity_source: VelocitySource,
    /// Stick dead zone of the remote, as a fraction of full deflection. Default 0.05.
    pub remote_dead_zone: f32,
    /// Refuse `LowState_` messages whose CRC does not match. Default true.
    pub verify_low_state_crc: bool,
    /// Folder the run's record goes to, `<name>-<unix time>.mcap` ([`crate::record`]);
    /// empty records nothing. Default `runs/deploy`.
    pub record_dir: String,
    /// Also serve the record's channels live on a Foxglove WebSocket at `HOST:PORT`
    /// (`common::live_view`), e.g. `0.0.0.0:8765` to watch from a laptop on the robot's
    /// network; needs `record_dir`. Empty: off. Default empty.
    pub live_view: String,
}

impl Default for RobotLinkConfig {
    fn default() -> Self {
        Self {
            name: "go2".to_owned(),
            scope: String::new(),
            idle_tick_period_s: 0.01,
            velocity_command_timeout_s: 0.5,
            velocity_source: VelocitySource::Bus,
            remote_dead_zone: 0.05,
            verify_low_state_crc: true,
            record_dir: "runs/deploy".to_owned(),
            live_view: String::new(),
        }
    }
}

/// `deploy.toml`: the bus, the robot link, optionally the network layout the weights must
/// have, and the controller's settings.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DeployRunConfig {
    /// The Zenoh session.
    pub bus: BusConfig,
    /// Robot keys and loop timing.
    pub robot: RobotLinkConfig,
    /// Hidden widths the accepted weights must have. Absent (the default): the widths the
    /// signed file itself declares (its `network` metadata), so that no section needs
    /// copying from the training run.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub network: Option<NetworkConfig>,
    /// Gains, pose, safety limits, trusted keys.
    pub deploy: DeployConfig,
}

impl DeployRunConfig {
    /// Reads and checks a `deploy.toml`.
    ///
    /// # Errors
    /// When the file cannot be read or parsed, or a value is out of range.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let config: Self =
            toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        config.validate()?;
        Ok(config)
    }

    /// Range checks of every section.
    ///
    /// # Errors
    /// The first offending value.
    pub fn validate(&self) -> anyhow::Result<()> {
        self.deploy.validate()?;
        self.keys()?;
        for (key, value) in [
            ("robot.idle_tick_period_s", self.robot.idle_tick_period_s),
            (
                "robot.velocity_command_timeout_s",
                self.robot.velocity_command_timeout_s,
            ),
        ] {
            anyhow::ensure!(
                value.is_finite() && value > 0.0 && value < 10.0,
                "{key} must be in (0, 10) s, is {value}"
            );
        }
        anyhow::ensure!(
            (0.0..1.0).contains(&self.robot.remote_dead_zone),
            "robot.remote_dead_zone must be in [0, 1)"
        );
        anyhow::ensure!(
            self.robot.live_view.is_empty() || !self.robot.record_dir.is_empty(),
            "robot.live_view serves the run's record: set robot.record_dir too"
        );
        Ok(())
    }

    /// The robot's keys.
    ///
    /// # Errors
    /// When the name or scope is not a valid key chunk.
    pub fn keys(&self) -> anyhow::Result<RobotKeys> {
        Ok(RobotKeys::new(&self.robot.name, &self.robot.scope)?)
    }
}

/// How to run deploy.
#[derive(Debug, Clone)]
pub struct DeployOptions {
    /// The configuration.
    pub config: DeployRunConfig,
    /// A signed weights envelope to start with (`--weights FILE`); otherwise deploy waits
    /// for weights on the weights key.
    pub initial_weights: Option<Vec<u8>>,
    /// Stop after this long (s); `None` runs until `stop` is set.
    pub duration_s: Option<f64>,
    /// Set to end the run (Ctrl-C handler, tests).
    pub stop: Arc<AtomicBool>,
}

/// Most events kept in the [`DeployReport`] (all are logged).
pub const MAX_REPORTED_EVENTS: usize = 10_000;

/// Most ticks whose timing a [`DeployReport`] keeps (about 8 minutes at 200 Hz); later
/// ticks are not timed.
pub const MAX_TIMED_TICKS: usize = 100_000;

/// One timed tick of the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickTiming {
    /// Run time when the tick's `LowState_` arrived (s since deploy started).
    pub time_s: f64,
    /// From that arrival to the `LowCmd_` being published (s): decode, controller tick,
    /// encode, CRC and the put.
    pub state_to_command_s: f64,
}

/// The loop's timing, for `deploy bench` and the run's record.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LoopTiming {
    /// Run time (s) of each policy step, oldest first (at most [`MAX_TIMED_TICKS`]).
    pub policy_step_times_s: Vec<f64>,
    /// Each tick that had a fresh state (at most [`MAX_TIMED_TICKS`]).
    pub ticks: Vec<TickTiming>,
}

/// What a run did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DeployReport {
    /// The link's counters.
    pub link: DeployLinkCounters,
    /// Controller ticks.
    pub ticks: u64,
    /// Ticks run by the idle timer or the watchdog deadline, without a state.
    pub ticks_without_state: u64,
    /// Policy steps (50 Hz).
    pub policy_steps: u64,
    /// Weights accepted (activated or retained while pinned).
    pub weights_accepted: u64,
    /// Weights refused, with the reason.
    pub weights_refused: Vec<String>,
    /// Safety events and transitions, controller time, oldest first.
    pub events: Vec<SafetyEvent>,
    /// The mode at the end.
    pub final_mode: Option<ControlMode>,
    /// The version running at the end.
    pub final_policy_version: Option<u64>,
    /// When the policy steps ran and how long each tick took.
    pub timing: LoopTiming,
    /// The run's record, when one was written.
    pub recording: Option<RecordingSummary>,
}

/// Logs each event (faults as warnings), records it and keeps it in the report.
fn record_events(
    report: &mut DeployReport,
    recorder: &mut Option<DeployRecorder>,
    events: Vec<SafetyEvent>,
) {
    for event in events {
        if let Some(recorder) = recorder {
            recorder.record_event(&event);
        }
        if event.kind.is_fault() {
            tracing::warn!("{event}");
        } else {
            tracing::info!("{event}");
        }
        if report.events.len() < MAX_REPORTED_EVENTS {
            report.events.push(event);
        }
    }
}

/// Offers a weights envelope to the store; logs and reports the outcome.
fn offer_weights(
    store: &mut PolicyStore,
    report: &mut DeployReport,
    bytes: &[u8],
) -> Option<OfferOutcome> {
    match store.offer(bytes) {
        Ok(outcome) => {
            report.weights_accepted += 1;
            match &outcome {
                OfferOutcome::Activated(policy) => tracing::info!(
                    version = policy.version(),
                    signer = policy.signer_fingerprint(),
                    "weights accepted"
                ),
                OfferOutcome::RetainedWhilePinned {
                    version,
                    pinned_version,
                } => tracing::info!(
                    version,
                    pinned_version,
                    "weights retained (a version is pinned)"
                ),
            }
            Some(outcome)
        }
        Err(error) => {
            tracing::warn!(%error, "weights refused; the running policy continues");
            report.weights_refused.push(error.to_string());
            None
        }
    }
}

/// Runs deploy until `duration_s` passes or `stop` is set (see the module docs).
///
/// # Errors
/// When the config is invalid, the initial weights are refused, the session cannot open or a
/// publication fails.
pub fn run(options: DeployOptions) -> anyhow::Result<DeployReport> {
    let config = &options.config;
    config.validate()?;
    let keys = config.keys()?;
    let mut store = PolicyStore::from_config(&config.deploy, config.network.clone())?;
    let mut report = DeployReport::default();
    if let Some(bytes) = &options.initial_weights {
        store
            .offer(bytes)
            .context("the weights given at start were refused")?;
        report.weights_accepted += 1;
    }
    let session = open_session(&config.bus, &[])?;
    let mut link = DeployLink::new(&session, &keys, config.robot.verify_low_state_crc)?;
    tracing::info!(
        low_state = %keys.low_state(),
        low_cmd = %keys.low_cmd(),
        velocity_command = %keys.velocity_command(),
        emergency_stop = %keys.emergency_stop(),
        weights = %keys.weights(),
        "deploy link up"
    );
    let clock = Instant::now();
    let finished = || {
        options.stop.load(Ordering::Relaxed)
            || options
                .duration_s
                .is_some_and(|limit| clock.elapsed().as_secs_f64() >= limit)
    };
    let mut emergency_stop_pending = false;
    if store.active().is_none() {
        tracing::info!("waiting for signed weights on {}", keys.weights());
    }
    let policy = loop {
        if let Some(policy) = store.active() {
            break Arc::clone(policy);
        }
        if finished() {
            report.link = link.counters();
            return Ok(report);
        }
        emergency_stop_pending |= link.emergency_stop_requested();
        for bytes in link.received_weights() {
            offer_weights(&mut store, &mut report, &bytes);
        }
        if store.active().is_none() {
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    let mut controller = Controller::new(config.deploy.clone(), policy)?;
    if emergency_stop_pending {
        controller.engage_emergency_stop(clock.elapsed().as_secs_f64());
    }
    let max_command = VelocityCommand {
        lin_vel_x_m_s: config.deploy.max_lin_vel_x_m_s,
        lin_vel_y_m_s: config.deploy.max_lin_vel_y_m_s,
        ang_vel_z_rad_s: config.deploy.max_ang_vel_z_rad_s,
    };
    let idle_period = Duration::from_secs_f64(config.robot.idle_tick_period_s);
    // The watchdog fires on "older than the timeout": wake just after it is due.
    let watchdog_wake =
        Duration::from_secs_f64(config.deploy.watchdog_timeout_s) + Duration::from_micros(500);
    let command_timeout_s = config.robot.velocity_command_timeout_s;
    let mut bus_command = (VelocityCommand::ZERO, f64::NEG_INFINITY);
    let mut remote_command = VelocityCommand::ZERO;
    let mut last_tick = Instant::now();
    let mut last_state: Option<Instant> = None;
    let mut low_cmd = LowCmd::go2_initial();
    let mut recorder = if config.robot.record_dir.is_empty() {
        None
    } else {
        let dir = Path::new(&config.robot.record_dir);
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let start_unix = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default()
            .saturating_sub(clock.elapsed());
        let path = dir.join(format!(
            "{}-{}.mcap",
            config.robot.name,
            start_unix.as_secs()
        ));
        let live_view = if config.robot.live_view.is_empty() {
            None
        } else {
            let view = LiveView::start(
                &config.robot.live_view,
                &format!("ppl-rs deploy `{}`", config.robot.name),
            )?;
            tracing::info!(address = %config.robot.live_view, "live view on a Foxglove WebSocket");
            Some(view)
        };
        let recorder = DeployRecorder::start(&path, start_unix.as_nanos() as u64, live_view)?;
        tracing::info!(path = %path.display(), "recording the run");
        Some(recorder)
    };
    while !finished() {
        let mut deadline = last_tick + idle_period;
        if let (Some(at), ControlMode::SoftStart | ControlMode::Policy) =
            (last_state, controller.mode())
        {
            deadline = deadline.min(at + watchdog_wake);
        }
        let state = link.wait_low_state(deadline);
        let now = Instant::now();
        let time_s = now.duration_since(clock).as_secs_f64();
        if link.emergency_stop_requested() {
            controller.engage_emergency_stop(time_s);
        }
        for bytes in link.received_weights() {
            if let Some(OfferOutcome::Activated(policy)) =
                offer_weights(&mut store, &mut report, &bytes)
            {
                controller.set_policy(time_s, policy);
            }
        }
        if let Some(command) = link.newest_velocity_command() {
            bus_command = (command, time_s);
        }
        let robot_state = state.as_ref().map(|s| {
            last_state = Some(now);
            if config.robot.velocity_source == VelocitySource::Remote {
                remote_command = WirelessRemote::parse(&s.wireless_remote)
                    .velocity_command(&max_command, config.robot.remote_dead_zone);
            }
            s.to_robot_low_state()
        });
        let command = match config.robot.velocity_source {
            VelocitySource::Bus if time_s - bus_command.1 <= command_timeout_s => bus_command.0,
            VelocitySource::Bus => VelocityCommand::ZERO,
            VelocitySource::Remote => remote_command,
        };
        let out = controller.tick(time_s, robot_state.as_ref(), command);
        if let Some(recorder) = &mut recorder {
            recorder.record_tick(time_s, robot_state.as_ref(), &command, &out);
        }
        last_tick = now;
        report.ticks += 1;
        if robot_state.is_none() {
            report.ticks_without_state += 1;
        }
        if out.policy_step.is_some() {
            report.policy_steps += 1;
            if report.timing.policy_step_times_s.len() < MAX_TIMED_TICKS {
                report.timing.policy_step_times_s.push(time_s);
            }
        }
        low_cmd.set_joint_commands(&out.joints);
        low_cmd.update_crc();
        link.publish_low_cmd(&low_cmd)?;
        if let Some(recorder) = &mut recorder {
            recorder.record_raw(time_s, state.as_ref(), &low_cmd);
        }
        if robot_state.is_some() && report.timing.ticks.len() < MAX_TIMED_TICKS {
            report.timing.ticks.push(TickTiming {
                time_s,
                state_to_command_s: now.elapsed().as_secs_f64(),
            });
        }
        record_events(&mut report, &mut recorder, controller.take_events());
    }
    if let Some(recorder) = recorder {
        let summary = recorder.finish()?;
        if summary.dropped > 0 {
            tracing::warn!(
                dropped = summary.dropped,
                "the disk fell behind: records were dropped"
            );
        }
        tracing::info!(path = %summary.path.display(), messages = summary.messages, "run recorded");
        report.recording = Some(summary);
    }
    report.link = link.counters();
    report.final_mode = Some(controller.mode());
    report.final_policy_version = Some(controller.policy().version());
    tracing::info!(
        ticks = report.ticks,
        policy_steps = report.policy_steps,
        mode = ?controller.mode(),
        "deploy stopped"
    );
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_config_is_valid_and_round_trips() {
        let config = DeployRunConfig::default();
        config.validate().expect("valid");
        let text = toml::to_string(&config).expect("serialise");
        assert_eq!(
            toml::from_str::<DeployRunConfig>(&text).expect("parse"),
            config
        );
        let parsed: DeployRunConfig = toml::from_str(
            "[robot]\nname = \"go2-lab\"\nscope = \"lab\"\nvelocity_source = \"remote\"\n",
        )
        .expect("parse");
        assert_eq!(parsed.keys().expect("keys").low_cmd(), "lab/rt/lowcmd");
        assert_eq!(parsed.robot.velocity_source, VelocitySource::Remote);
        assert!(toml::from_str::<DeployRunConfig>("[robot]\nnmae = \"x\"\n").is_err());
        let bad = DeployRunConfig {
            robot: RobotLinkConfig {
                name: "a/b".to_owned(),
                ..RobotLinkConfig::default()
            },
            ..DeployRunConfig::default()
        };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn a_live_view_without_a_record_is_refused() {
        let live_only = DeployRunConfig {
            robot: RobotLinkConfig {
                record_dir: String::new(),
                live_view: "127.0.0.1:8765".to_owned(),
                ..RobotLinkConfig::default()
            },
            ..DeployRunConfig::default()
        };
        let error = live_only.validate().expect_err("needs a record");
        assert!(error.to_string().contains("robot.record_dir"), "{error}");
        let with_record = DeployRunConfig {
            robot: RobotLinkConfig {
                live_view: "127.0.0.1:8765".to_owned(),
                ..RobotLinkConfig::default()
            },
            ..DeployRunConfig::default()
        };
        with_record.validate().expect("valid");
    }

    #[test]
    fn example_config_parses_and_validates() {
        let config: DeployRunConfig =
            toml::from_str(include_str!("../deploy.example.toml")).expect("parse");
        config.validate().expect("valid");
        assert_eq!(config.deploy.trusted_weights_public_keys.len(), 1);
        crate::weights::WeightsVerifyingKey::from_hex(
            &config.deploy.trusted_weights_public_keys[0],
        )
        .expect("the example key is a valid ed25519 key");
    }
}
