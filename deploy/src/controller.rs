//! The policy controller: no I/O, an injected clock, one code path for the robot, the
//! simulated robot and log replay.
//!
//! Call [`Controller::tick`] with the controller clock's time on every state that arrives
//! (200 Hz from sim-robot, up to 500 Hz from a Go2) and also on a timer when none arrives
//! (every few ms), so the watchdog can act; send the returned joint commands each time. Each
//! tick:
//! 1. the safety supervisor takes the state, runs the watchdog and moves between modes
//!    ([`crate::safety`]);
//! 2. in policy mode, on the first tick at or after each 20 ms boundary of the clock (not
//!    every n-th state), one policy step runs: o_p is built from the latest state by
//!    [`common::proprioception`], the code the simulator runs, and pushed into the 5-frame history
//!    (filled with the first frame when the policy engages, as at an episode start), the
//!    estimator and actor run ([`common::nn::PolicyNetworks::act_deterministic`]), and the
//!    clipped action a gives the joint targets q* = q₀ + 0.25·a (eq. 2);
//! 3. targets are clamped to the joint ranges and the torque bound, and sent with the
//!    configured kp and kd (or damping / soft-start commands).
//!
//! Between policy steps the targets are held (the robot's motor drivers close the PD loop),
//! but the torque clamp is re-evaluated at every tick against the latest state.

use crate::config::{DeployConfig, DeployConfigError};
use crate::robot_io::{JointCommand, RobotLowState};
use crate::safety::{
    ControlMode, DampingCause, RearmError, SafetyEvent, SafetyEventKind, SafetySupervisor,
};
use crate::weights::VerifiedPolicy;
use common::layout::{
    apply_scales, COMMAND_DIM, COMMAND_SEGMENTS, ESTIMATE_DIM, HISTORY_DIM, NUM_JOINTS,
    POLICY_DT_S, PROPRIO_DIM,
};
use common::nn::PolicyWorkspace;
use common::proprioception::{joint_targets, ProprioHistory};
use std::sync::Arc;

/// The velocity command (v_x, v_y, ω_z) in the base frame.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct VelocityCommand {
    /// Forward speed (m/s).
    pub lin_vel_x_m_s: f32,
    /// Leftward speed (m/s).
    pub lin_vel_y_m_s: f32,
    /// Yaw rate, counter-clockwise (rad/s).
    pub ang_vel_z_rad_s: f32,
}

impl VelocityCommand {
    /// Standing still.
    pub const ZERO: VelocityCommand = VelocityCommand {
        lin_vel_x_m_s: 0.0,
        lin_vel_y_m_s: 0.0,
        ang_vel_z_rad_s: 0.0,
    };

    /// The command clamped to ±`max` per component; non-finite components read 0.
    pub fn clamped(&self, max: &VelocityCommand) -> VelocityCommand {
        let clamp = |value: f32, bound: f32| {
            if value.is_finite() {
                value.clamp(-bound, bound)
            } else {
                0.0
            }
        };
        VelocityCommand {
            lin_vel_x_m_s: clamp(self.lin_vel_x_m_s, max.lin_vel_x_m_s),
            lin_vel_y_m_s: clamp(self.lin_vel_y_m_s, max.lin_vel_y_m_s),
            ang_vel_z_rad_s: clamp(self.ang_vel_z_rad_s, max.ang_vel_z_rad_s),
        }
    }

    /// The network input: each component times its [`COMMAND_SEGMENTS`] scale.
    pub fn to_network_input(&self) -> [f32; COMMAND_DIM] {
        let physical = [self.lin_vel_x_m_s, self.lin_vel_y_m_s, self.ang_vel_z_rad_s];
        let mut scaled = [0.0; COMMAND_DIM];
        apply_scales(&COMMAND_SEGMENTS, &physical, &mut scaled);
        scaled
    }
}

/// What one policy step computed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicyStep {
    /// Version of the weights that ran.
    pub policy_version: u64,
    /// The clipped action a (12).
    pub action: [f32; NUM_JOINTS],
    /// Estimator output: v̂ (m/s), ĉ logits, ẑ (29).
    pub estimate: [f32; ESTIMATE_DIM],
    /// q₀ + 0.25·a before the safety clamps (rad).
    pub joint_targets_rad: [f32; NUM_JOINTS],
}

/// What one tick sends and why.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowCommandOut {
    /// One command per joint, joint order.
    pub joints: [JointCommand; NUM_JOINTS],
    /// The mode these commands come from.
    pub mode: ControlMode,
    /// The policy step, on ticks where one ran.
    pub policy_step: Option<PolicyStep>,
}

/// The deploy controller (see the module docs).
#[derive(Debug)]
pub struct Controller {
    config: DeployConfig,
    max_command: VelocityCommand,
    safety: SafetySupervisor,
    policy: Arc<VerifiedPolicy>,
    workspace: PolicyWorkspace,
    history: ProprioHistory,
    history_started: bool,
    proprio: [f32; PROPRIO_DIM],
    last_action: [f32; NUM_JOINTS],
    targets_rad: [f32; NUM_JOINTS],
    next_policy_time_s: Option<f64>,
}

impl Controller {
    /// A controller waiting for its first state, running `policy`.
    ///
    /// # Errors
    /// [`DeployConfigError`] if `config` does not validate.
    pub fn new(
        config: DeployConfig,
        policy: Arc<VerifiedPolicy>,
    ) -> Result<Self, DeployConfigError> {
        config.validate()?;
        let workspace = PolicyWorkspace::new(policy.networks(), 1);
        Ok(Self {
            max_command: VelocityCommand {
                lin_vel_x_m_s: config.max_lin_vel_x_m_s,
                lin_vel_y_m_s: config.max_lin_vel_y_m_s,
                ang_vel_z_rad_s: config.max_ang_vel_z_rad_s,
            },
            safety: SafetySupervisor::new(&config),
            policy,
            workspace,
            history: ProprioHistory::default(),
            history_started: false,
            proprio: [0.0; PROPRIO_DIM],
            last_action: [0.0; NUM_JOINTS],
            targets_rad: config.default_joint_pos_rad,
            next_policy_time_s: None,
            config,
        })
    }

    /// One control tick at controller time `time_s` (seconds of a monotonic clock: the
    /// robot's receive time, the simulation's time, or the log's), with `state` if a fresh
    /// one arrived since the last tick. Allocation-free except when an event is recorded.
    pub fn tick(
        &mut self,
        time_s: f64,
        state: Option<&RobotLowState>,
        command: VelocityCommand,
    ) -> LowCommandOut {
        self.safety.observe(time_s, state);
        let mut policy_step = None;
        let (kp, kd) = (self.config.kp_n_m_per_rad, self.config.kd_n_m_s_per_rad);
        let joints = match self.safety.mode() {
            ControlMode::WaitingForState | ControlMode::Damping(_) => {
                self.reset_policy_state();
                self.safety.damping_commands()
            }
            ControlMode::SoftStart => {
                self.reset_policy_state();
                let (targets, ramped_kp) = self.safety.soft_start_targets(time_s, kp);
                self.pd_commands(time_s, targets, ramped_kp, kd)
            }
            ControlMode::Policy => {
                if self.policy_due(time_s) {
                    policy_step = self.policy_step(time_s, command);
                }
                if matches!(self.safety.mode(), ControlMode::Damping(_)) {
                    self.safety.damping_commands()
                } else {
                    self.pd_commands(time_s, self.targets_rad, kp, kd)
                }
            }
        };
        LowCommandOut {
            joints,
            mode: self.safety.mode(),
            policy_step,
        }
    }

    fn reset_policy_state(&mut self) {
        self.history_started = false;
        self.next_policy_time_s = None;
        self.last_action = [0.0; NUM_JOINTS];
        self.targets_rad = self.config.default_joint_pos_rad;
    }

    /// Clock decimation: due on the first tick within the tolerance of the next 20 ms
    /// boundary; the schedule keeps its phase, and restarts from now after a gap longer than
    /// one period (no burst of catch-up steps).
    fn policy_due(&mut self, time_s: f64) -> bool {
        let period_s = f64::from(POLICY_DT_S);
        match self.next_policy_time_s {
            None => {
                self.next_policy_time_s = Some(time_s + period_s);
                true
            }
            Some(next) if time_s + self.config.policy_tick_tolerance_s >= next => {
                let following = next + period_s;
                self.next_policy_time_s = Some(
                    if time_s + self.config.policy_tick_tolerance_s >= following {
                        time_s + period_s
                    } else {
                        following
                    },
                );
                true
            }
            Some(_) => false,
        }
    }

    fn policy_step(&mut self, time_s: f64, command: VelocityCommand) -> Option<PolicyStep> {
        let state = *self.safety.latest_state()?;
        write_proprioception(
            &state,
            &self.config.default_joint_pos_rad,
            &self.last_action,
            &mut self.proprio,
        );
        if self.history_started {
            self.history.push(&self.proprio);
        } else {
            // Engaging the policy starts an episode: the history is filled with this frame.
            self.history.fill(&self.proprio);
            self.history_started = true;
        }
        let command_input = command.clamped(&self.max_command).to_network_input();
        let (action, estimate) = self.policy.networks().act_deterministic(
            self.history.as_slice(),
            &self.proprio,
            &command_input,
            &mut self.workspace,
        );
        if !action.iter().all(|a| a.is_finite()) {
            self.safety.trip(time_s, DampingCause::NonFiniteAction);
            return None;
        }
        let (action, joint_targets_rad) = joint_targets(
            &self.config.default_joint_pos_rad,
            &action,
            self.config.action_clip,
        );
        self.last_action = action;
        self.targets_rad = joint_targets_rad;
        Some(PolicyStep {
            policy_version: self.policy.version(),
            action,
            estimate,
            joint_targets_rad,
        })
    }

    fn pd_commands(
        &mut self,
        time_s: f64,
        mut targets_rad: [f32; NUM_JOINTS],
        kp: f32,
        kd: f32,
    ) -> [JointCommand; NUM_JOINTS] {
        self.safety.limit_targets(time_s, &mut targets_rad, kp, kd);
        targets_rad.map(|position_rad| JointCommand {
            position_rad,
            velocity_rad_s: 0.0,
            kp_n_m_per_rad: kp,
            kd_n_m_s_per_rad: kd,
            torque_n_m: 0.0,
        })
    }

    /// Hot swap: `policy` runs from the next policy step on (call between two ticks; the
    /// history and last action carry over, so no tick is missed). Records the swap.
    pub fn set_policy(&mut self, time_s: f64, policy: Arc<VerifiedPolicy>) {
        if policy.networks().config() != self.policy.networks().config() {
            self.workspace = PolicyWorkspace::new(policy.networks(), 1);
        }
        let from_version = self.policy.version();
        let to_version = policy.version();
        self.policy = policy;
        self.safety.record(
            time_s,
            SafetyEventKind::PolicySwapped {
                from_version,
                to_version,
            },
        );
    }

    /// The running policy.
    pub fn policy(&self) -> &Arc<VerifiedPolicy> {
        &self.policy
    }

    /// The e-stop input: latched damping until [`Controller::rearm`].
    pub fn engage_emergency_stop(&mut self, time_s: f64) {
        self.safety.engage_emergency_stop(time_s);
    }

    /// Leaves damping through a new soft start (an operator's decision).
    ///
    /// # Errors
    /// As [`SafetySupervisor::rearm`].
    pub fn rearm(&mut self, time_s: f64) -> Result<(), RearmError> {
        self.safety.rearm(time_s)
    }

    /// The current mode.
    pub fn mode(&self) -> ControlMode {
        self.safety.mode()
    }

    /// Drains the recorded events (faults and transitions), oldest first.
    pub fn take_events(&mut self) -> Vec<SafetyEvent> {
        self.safety.take_events()
    }

    /// The estimator's input o_H (210, oldest frame first) as of the last policy step.
    pub fn history(&self) -> &[f32; HISTORY_DIM] {
        self.history.as_slice()
    }

    /// The newest o_p (42, scaled) as of the last policy step.
    pub fn proprioception(&self) -> &[f32; PROPRIO_DIM] {
        &self.proprio
    }

    /// The configuration in use.
    pub fn config(&self) -> &DeployConfig {
        &self.config
    }
}

/// Writes o_p (42, [`common::proprioception::write_proprioception`], the code the simulator
/// runs): gyroscope (base frame), projected gravity, joint positions minus the default pose,
/// joint velocities, last action.
pub fn write_proprioception(
    state: &RobotLowState,
    default_joint_pos_rad: &[f32; NUM_JOINTS],
    last_action: &[f32; NUM_JOINTS],
    out: &mut [f32; PROPRIO_DIM],
) {
    common::proprioception::write_proprioception(
        &state.proprioceptive_state(),
        default_joint_pos_rad,
        last_action,
        out,
    );
}

#[cfg(test)]
mod tests;
