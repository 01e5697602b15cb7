//! The record of a deploy run (issue 8 §1): what the robot reported, what deploy commanded,
//! what the estimator believed and every safety event, as an MCAP file Foxglove opens.
//!
//! | topic | schema | when |
//! |---|---|---|
//! | `/deploy/state` | `ppl.deploy.RobotState`: joint positions and velocities, IMU quaternion and gyroscope | every tick with a fresh `LowState_` (200 Hz) |
//! | `/deploy/command` | `ppl.deploy.Command`: mode, velocity command, joint targets and gains | every tick, i.e. every `LowCmd_` |
//! | `/deploy/policy` | `ppl.deploy.PolicyStep`: policy version, action, v̂, collision probabilities sigmoid(ĉ) by body part, ẑ | every policy step (50 Hz) |
//! | `/deploy/events` | `ppl.deploy.Event`: the event as text, and whether it is a fault | each safety event or mode change |
//! | `/rt/lowstate` | `unitree_go/msg/LowState` (ros2msg), the robot's message as CDR | as `/deploy/state` |
//! | `/rt/lowcmd` | `unitree_go/msg/LowCmd` (ros2msg), deploy's message as CDR | as `/deploy/command` |
//!
//! The two raw channels carry Unitree's messages byte for byte as on the wire (re-encoded
//! from the decoded message, which round-trips exactly), with the schema built from the
//! codec's own field list ([`common::unitree::ros2msg_definition`]): ROS 2 tools and
//! Foxglove decode them as `unitree_go` messages.
//!
//! Log times are unix nanoseconds. The 200 Hz loop never waits on the disk: it hands each
//! record to a writer thread through a bounded queue and counts, rather than waits for,
//! records the queue has no room for ([`RecordingSummary::dropped`]). In Foxglove: a Plot
//! panel on `/deploy/policy.base_velocity_estimated_m_s[0]` against
//! `/deploy/command.velocity_command[0]`, a State Transitions panel on `/deploy/command.mode`,
//! a Raw Messages panel on `/deploy/events`.

use crate::controller::{LowCommandOut, VelocityCommand};
use crate::robot_io::RobotLowState;
use crate::safety::SafetyEvent;
use crate::unitree::{LowCmd, LowState};
use common::layout::{
    COLLISION_NAMES, ESTIMATE_COLLISION_LOGITS, ESTIMATE_LATENT, ESTIMATE_VELOCITY,
};
use common::live_view::LiveView;
use common::mcap_file::{object_schema, McapWriteError, McapWriter};
use common::unitree::{ros2msg_definition, UnitreeMessage};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;

/// Records the queue holds before the loop starts dropping them (≈ 5 s at 200 Hz × 3).
const QUEUE_RECORDS: usize = 4096;

/// Topics in channel order.
const TOPICS: [(&str, &str, &[&str]); 4] = [
    (
        "/deploy/state",
        "ppl.deploy.RobotState",
        &[
            "time_s",
            "joint_pos_rad",
            "joint_vel_rad_s",
            "imu_quaternion_wxyz",
            "imu_gyroscope_rad_s",
        ],
    ),
    (
        "/deploy/command",
        "ppl.deploy.Command",
        &[
            "time_s",
            "mode",
            "velocity_command",
            "joint_target_rad",
            "kp_n_m_per_rad",
            "kd_n_m_s_per_rad",
        ],
    ),
    (
        "/deploy/policy",
        "ppl.deploy.PolicyStep",
        &[
            "time_s",
            "policy_version",
            "action",
            "joint_targets_rad",
            "base_velocity_estimated_m_s",
            "collision_names",
            "collision_probability",
            "latent_estimate",
        ],
    ),
    (
        "/deploy/events",
        "ppl.deploy.Event",
        &["time_s", "fault", "event"],
    ),
];

/// Channel index of `/rt/lowstate`, after the JSON [`TOPICS`].
const RAW_LOW_STATE: usize = TOPICS.len();
/// Channel index of `/rt/lowcmd`.
const RAW_LOW_CMD: usize = TOPICS.len() + 1;

/// What a record carries: JSON, or a Unitree message to write as CDR.
enum Body {
    Json(Value),
    LowState(Box<LowState>),
    LowCmd(Box<LowCmd>),
}

/// One message for the writer thread: its channel index, deploy time (s) and body.
struct Entry {
    topic: usize,
    time_s: f64,
    body: Body,
}

/// What a finished recording holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordingSummary {
    /// The file.
    pub path: PathBuf,
    /// Messages written.
    pub messages: u32,
    /// Records the loop could not queue (the disk fell behind).
    pub dropped: u64,
}

/// A recording in progress: the loop side of the queue.
#[derive(Debug)]
pub struct DeployRecorder {
    queue: Option<SyncSender<Entry>>,
    writer: Option<JoinHandle<Result<u32, McapWriteError>>>,
    path: PathBuf,
    dropped: u64,
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

impl DeployRecorder {
    /// Creates `path` and starts the writer thread; `start_unix_ns` is the unix time of
    /// deploy time 0. With `live`, the writer thread also serves every record there.
    ///
    /// # Errors
    /// When the file cannot be created or the thread cannot start.
    pub fn start(
        path: &Path,
        start_unix_ns: u64,
        live: Option<Arc<LiveView>>,
    ) -> Result<Self, McapWriteError> {
        let mut writer =
            McapWriter::create(path, concat!("ppl-rs deploy ", env!("CARGO_PKG_VERSION")))?;
        writer.mirror_to(live);
        let mut channels = [0u16; TOPICS.len() + 2];
        for (channel, (topic, schema, fields)) in channels.iter_mut().zip(TOPICS) {
            *channel = writer.add_channel(topic, schema, &object_schema(schema, fields))?;
        }
        for (index, topic, name, definition) in [
            (
                RAW_LOW_STATE,
                "/rt/lowstate",
                LowState::MSG_NAME,
                ros2msg_definition::<LowState>(),
            ),
            (
                RAW_LOW_CMD,
                "/rt/lowcmd",
                LowCmd::MSG_NAME,
                ros2msg_definition::<LowCmd>(),
            ),
        ] {
            channels[index] = writer.add_raw_channel(
                topic,
                &format!("{}/msg/{name}", common::unitree::codec::ROS_PACKAGE),
                "ros2msg",
                definition.as_bytes(),
                "cdr",
            )?;
        }
        let (queue, entries) = sync_channel::<Entry>(QUEUE_RECORDS);
        let display = path.display().to_string();
        let handle = std::thread::Builder::new()
            .name("deploy-record".into())
            .spawn(move || {
                let mut unflushed = 0;
                for entry in entries {
                    let ns = start_unix_ns.saturating_add((entry.time_s.max(0.0) * 1e9) as u64);
                    let channel = channels[entry.topic];
                    match entry.body {
                        Body::Json(value) => writer.write(channel, ns, &value)?,
                        Body::LowState(state) => {
                            writer.write_bytes(channel, ns, &state.to_cdr())?
                        }
                        Body::LowCmd(command) => {
                            writer.write_bytes(channel, ns, &command.to_cdr())?
                        }
                    }
                    unflushed += 1;
                    // Flush about once a second of 200 Hz traffic: a crash loses little.
                    if unflushed >= 600 {
                        writer.flush()?;
                        unflushed = 0;
                    }
                }
                writer.finish()
            })
            .map_err(|e| McapWriteError {
                path: display,
                message: format!("cannot start the writer thread: {e}"),
            })?;
        Ok(Self {
            queue: Some(queue),
            writer: Some(handle),
            path: path.to_owned(),
            dropped: 0,
        })
    }

    fn push(&mut self, topic: usize, time_s: f64, body: Body) {
        let Some(queue) = &self.queue else {
            return;
        };
        match queue.try_send(Entry {
            topic,
            time_s,
            body,
        }) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => self.dropped += 1,
            Err(TrySendError::Disconnected(_)) => {
                // The writer failed; its error comes out of `finish`.
                self.dropped += 1;
                self.queue = None;
            }
        }
    }

    /// Records one tick: the state it acted on (if fresh), the command it sent and the
    /// policy step it ran (if any).
    pub fn record_tick(
        &mut self,
        time_s: f64,
        state: Option<&RobotLowState>,
        velocity_command: &VelocityCommand,
        out: &LowCommandOut,
    ) {
        if let Some(state) = state {
            self.push(
                0,
                time_s,
                Body::Json(json!({
                    "time_s": time_s,
                    "joint_pos_rad": state.joint_pos_rad,
                    "joint_vel_rad_s": state.joint_vel_rad_s,
                    "imu_quaternion_wxyz": state.imu_quaternion_wxyz,
                    "imu_gyroscope_rad_s": state.imu_gyroscope_rad_s,
                })),
            );
        }
        let joints = &out.joints;
        self.push(
            1,
            time_s,
            Body::Json(json!({
                "time_s": time_s,
                "mode": format!("{:?}", out.mode),
                "velocity_command": [
                    velocity_command.lin_vel_x_m_s,
                    velocity_command.lin_vel_y_m_s,
                    velocity_command.ang_vel_z_rad_s,
                ],
                "joint_target_rad": joints.map(|j| j.position_rad),
                "kp_n_m_per_rad": joints.map(|j| j.kp_n_m_per_rad),
                "kd_n_m_s_per_rad": joints.map(|j| j.kd_n_m_s_per_rad),
            })),
        );
        if let Some(step) = &out.policy_step {
            let probabilities: Vec<f32> = step.estimate[ESTIMATE_COLLISION_LOGITS]
                .iter()
                .map(|&logit| sigmoid(logit))
                .collect();
            self.push(
                2,
                time_s,
                Body::Json(json!({
                    "time_s": time_s,
                    "policy_version": step.policy_version,
                    "action": step.action,
                    "joint_targets_rad": step.joint_targets_rad,
                    "base_velocity_estimated_m_s": &step.estimate[ESTIMATE_VELOCITY],
                    "collision_names": COLLISION_NAMES,
                    "collision_probability": probabilities,
                    "latent_estimate": &step.estimate[ESTIMATE_LATENT],
                })),
            );
        }
    }

    /// Records the `LowState_` a tick acted on and the `LowCmd_` it sent, as CDR.
    pub fn record_raw(&mut self, time_s: f64, state: Option<&LowState>, command: &LowCmd) {
        if let Some(state) = state {
            self.push(RAW_LOW_STATE, time_s, Body::LowState(Box::new(*state)));
        }
        self.push(RAW_LOW_CMD, time_s, Body::LowCmd(Box::new(*command)));
    }

    /// Records a safety event or mode change.
    pub fn record_event(&mut self, event: &SafetyEvent) {
        self.push(
            3,
            event.time_s,
            Body::Json(json!({
                "time_s": event.time_s,
                "fault": event.kind.is_fault(),
                "event": event.to_string(),
            })),
        );
    }

    /// Closes the queue, waits for the writer to drain it and closes the file.
    ///
    /// # Errors
    /// The writer's first error (the file could not be written).
    pub fn finish(mut self) -> Result<RecordingSummary, McapWriteError> {
        self.queue = None;
        let messages = match self.writer.take().map(JoinHandle::join) {
            Some(Ok(result)) => result?,
            Some(Err(_)) | None => {
                return Err(McapWriteError {
                    path: self.path.display().to_string(),
                    message: "the writer thread panicked".into(),
                })
            }
        };
        Ok(RecordingSummary {
            path: self.path.clone(),
            messages,
            dropped: self.dropped,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot_io::JointCommand;
    use crate::safety::{ControlMode, SafetyEventKind};
    use common::layout::{ESTIMATE_DIM, NUM_JOINTS};

    #[test]
    fn a_recording_holds_every_channel_in_time_order() {
        let dir = std::env::temp_dir().join(format!("ppl-deploy-record-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("run.mcap");
        let start_ns = 1_700_000_000_000_000_000;
        let mut recorder = DeployRecorder::start(&path, start_ns, None).expect("start");
        let state = RobotLowState {
            joint_pos_rad: [0.1; NUM_JOINTS],
            joint_vel_rad_s: [0.0; NUM_JOINTS],
            imu_quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
            imu_gyroscope_rad_s: [0.0; 3],
        };
        let joint = JointCommand {
            position_rad: 0.5,
            velocity_rad_s: 0.0,
            kp_n_m_per_rad: 20.0,
            kd_n_m_s_per_rad: 0.5,
            torque_n_m: 0.0,
        };
        let mut estimate = [0.0_f32; ESTIMATE_DIM];
        estimate[ESTIMATE_COLLISION_LOGITS.start] = 10.0;
        let out = LowCommandOut {
            joints: [joint; NUM_JOINTS],
            mode: ControlMode::Policy,
            policy_step: Some(crate::controller::PolicyStep {
                policy_version: 7,
                action: [0.0; NUM_JOINTS],
                estimate,
                joint_targets_rad: [0.5; NUM_JOINTS],
            }),
        };
        let command = VelocityCommand {
            lin_vel_x_m_s: 0.3,
            ..VelocityCommand::ZERO
        };
        let low_state = LowState {
            tick: 42,
            ..LowState::default()
        };
        let low_cmd = LowCmd::go2_initial();
        for tick in 0..10 {
            let time_s = f64::from(tick) * 0.005;
            recorder.record_tick(time_s, Some(&state), &command, &out);
            recorder.record_raw(time_s, Some(&low_state), &low_cmd);
        }
        recorder.record_event(&SafetyEvent {
            time_s: 0.05,
            kind: SafetyEventKind::PolicyEngaged,
        });
        let summary = recorder.finish().expect("finish");
        assert_eq!((summary.messages, summary.dropped), (51, 0));

        let bytes = std::fs::read(&path).expect("read");
        let mut per_topic = std::collections::BTreeMap::<String, usize>::new();
        let mut last_time = 0;
        for message in mcap::MessageStream::new(&bytes).expect("mcap") {
            let message = message.expect("message");
            assert!(message.log_time >= start_ns);
            assert!(message.log_time >= last_time, "log times in order");
            last_time = message.log_time;
            *per_topic.entry(message.channel.topic.clone()).or_default() += 1;
            if message.channel.message_encoding != "json" {
                assert!(message.channel.topic.starts_with("/rt/"));
            }
            let value: Value = serde_json::from_slice(&message.data).unwrap_or(Value::Null);
            if message.channel.topic == "/deploy/policy" {
                assert_eq!(value["policy_version"], 7);
                let head = value["collision_probability"][0].as_f64().expect("number");
                assert!(head > 0.99, "sigmoid of the head logit 10 is {head}");
                assert_eq!(value["collision_names"][0], "head");
            }
            if message.channel.topic == "/rt/lowstate" {
                let schema = message.channel.schema.as_ref().expect("schema");
                assert_eq!(schema.name, "unitree_go/msg/LowState");
                assert_eq!(
                    (
                        schema.encoding.as_str(),
                        message.channel.message_encoding.as_str()
                    ),
                    ("ros2msg", "cdr")
                );
                let decoded = LowState::from_cdr(&message.data).expect("CDR decodes");
                assert_eq!(decoded.tick, 42);
            }
            if message.channel.topic == "/rt/lowcmd" {
                assert_eq!(LowCmd::from_cdr(&message.data).expect("decodes"), low_cmd);
            }
            if message.channel.topic == "/deploy/command" {
                assert_eq!(value["mode"], "Policy");
                assert!((value["velocity_command"][0].as_f64().expect("x") - 0.3).abs() < 1e-6);
            }
        }
        assert_eq!(per_topic["/deploy/state"], 10);
        assert_eq!(per_topic["/deploy/command"], 10);
        assert_eq!(per_topic["/deploy/policy"], 10);
        assert_eq!(per_topic["/deploy/events"], 1);
        assert_eq!(per_topic["/rt/lowstate"], 10);
        assert_eq!(per_topic["/rt/lowcmd"], 10);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn an_unwritable_path_is_refused_at_start() {
        let error = DeployRecorder::start(Path::new("/no/such/dir/run.mcap"), 0, None)
            .expect_err("cannot create");
        assert!(error.path.contains("/no/such/dir"), "{error}");
    }
}
