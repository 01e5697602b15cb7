//! What keeps the robot safe whatever the policy and the bus do: the stale-state watchdog,
//! the soft start, the e-stop, the joint-limit and torque clamps, and the record of every
//! fault (SPEC §7).
//!
//! Modes and transitions (all driven by the controller's injected clock):
//! - [`ControlMode::WaitingForState`] → first valid state → [`ControlMode::SoftStart`];
//! - soft start: targets move linearly from the measured pose to the default pose over
//!   `soft_start_duration_s` while kp ramps linearly from `soft_start_initial_kp_fraction`
//!   of its policy value to the full value (kd is the policy's from the start), then →
//!   [`ControlMode::Policy`];
//! - in soft start or policy: no fresh state for longer than `watchdog_timeout_s`, an e-stop
//!   a non-finite action or a non-finite clock → [`ControlMode::Damping`] (kp 0, kd `damping_kd_n_m_s_per_rad`,
//!   no feed-forward): the motors brake the joints without holding a pose. Damping latches:
//!   only [`SafetySupervisor::rearm`] (an operator's decision, with fresh state at hand)
//!   leaves it, through a new soft start.
//!
//! A state with a non-finite value or a degenerate IMU quaternion is not fresh: it is
//! recorded and ignored, so a stream of them trips the watchdog.

use crate::config::DeployConfig;
use crate::robot_io::{JointCommand, RobotLowState};
use common::layout::{JOINT_NAMES, NUM_JOINTS};
use std::collections::VecDeque;
use std::fmt;

/// Most events held before [`SafetySupervisor::take_events`] drains them; beyond it the
/// oldest are dropped and counted.
pub const MAX_PENDING_EVENTS: usize = 1024;

/// What the controller is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlMode {
    /// No valid state received yet: damping commands.
    WaitingForState,
    /// Moving from the measured pose to the default pose.
    SoftStart,
    /// The policy drives the targets at 50 Hz.
    Policy,
    /// Latched damping (kp 0, small kd) until re-armed.
    Damping(DampingCause),
}

/// Why the controller is damping.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DampingCause {
    /// The watchdog: no fresh state within the timeout.
    StaleState,
    /// The e-stop input.
    EmergencyStop,
    /// The policy produced a non-finite action.
    NonFiniteAction,
    /// The controller clock read NaN or infinity (a fault of the caller).
    InvalidClock,
}

/// Why a received state was ignored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InvalidState {
    /// A joint or IMU value is NaN or infinite.
    NonFinite,
    /// The IMU quaternion's norm is far from 1 (below 0.5 or above 1.5).
    DegenerateQuaternion,
}

/// A set of joints (bit `j` = joint `j` of [`JOINT_NAMES`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct JointSet(pub u16);

impl JointSet {
    /// Adds joint `joint`.
    pub fn insert(&mut self, joint: usize) {
        self.0 |= 1 << joint;
    }
    /// Whether joint `joint` is in the set.
    pub fn contains(&self, joint: usize) -> bool {
        self.0 & (1 << joint) != 0
    }
    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.0 == 0
    }
}

impl fmt::Display for JointSet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names: Vec<&str> = (0..NUM_JOINTS)
            .filter(|&j| self.contains(j))
            .map(|j| JOINT_NAMES[j])
            .collect();
        write!(f, "[{}]", names.join(", "))
    }
}

/// What happened.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SafetyEventKind {
    /// First valid state or re-arm: soft start begun from the measured pose.
    SoftStartBegun,
    /// Soft start done: the policy drives.
    PolicyEngaged,
    /// Fault: the watchdog fired (`age_s` since the last fresh state) → damping.
    StaleState {
        /// Time since the last fresh state (s).
        age_s: f64,
    },
    /// Fault: a state was ignored (first of a run of invalid states).
    InvalidState {
        /// What was wrong.
        reason: InvalidState,
    },
    /// Fault: the policy's action was not finite → damping.
    NonFiniteAction,
    /// Fault: the e-stop was engaged → latched damping.
    EmergencyStop,
    /// Fault: the controller clock was not finite → damping.
    InvalidClock,
    /// The operator re-armed after damping.
    Rearmed,
    /// Fault: targets of these joints were clamped to their joint range (reported when the
    /// set changes to a non-empty one).
    JointLimitClamped {
        /// Joints clamped.
        joints: JointSet,
    },
    /// Fault: targets of these joints were pulled in to keep the PD torque within bounds
    /// (reported when the set changes to a non-empty one).
    TorqueLimitClamped {
        /// Joints clamped.
        joints: JointSet,
    },
    /// New weights took over between two control ticks.
    PolicySwapped {
        /// Version that ran before.
        from_version: u64,
        /// Version that runs now.
        to_version: u64,
    },
}

impl SafetyEventKind {
    /// Whether this is a fault (as opposed to a normal transition).
    pub fn is_fault(&self) -> bool {
        !matches!(
            self,
            Self::SoftStartBegun | Self::PolicyEngaged | Self::Rearmed | Self::PolicySwapped { .. }
        )
    }
}

/// One recorded event, at the controller clock's time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyEvent {
    /// Controller time (s).
    pub time_s: f64,
    /// What happened.
    pub kind: SafetyEventKind,
}

impl fmt::Display for SafetyEvent {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "t={:.3}s ", self.time_s)?;
        match self.kind {
            SafetyEventKind::SoftStartBegun => write!(f, "soft start begun"),
            SafetyEventKind::PolicyEngaged => write!(f, "policy engaged"),
            SafetyEventKind::StaleState { age_s } => {
                write!(
                    f,
                    "fault: no fresh state for {:.1} ms, damping",
                    age_s * 1e3
                )
            }
            SafetyEventKind::InvalidState { reason } => {
                write!(f, "fault: state ignored ({reason:?})")
            }
            SafetyEventKind::NonFiniteAction => write!(f, "fault: non-finite action, damping"),
            SafetyEventKind::EmergencyStop => write!(f, "fault: e-stop, damping latched"),
            SafetyEventKind::InvalidClock => {
                write!(f, "fault: non-finite controller time, damping")
            }
            SafetyEventKind::Rearmed => write!(f, "re-armed"),
            SafetyEventKind::JointLimitClamped { joints } => {
                write!(f, "fault: joint-limit clamp on {joints}")
            }
            SafetyEventKind::TorqueLimitClamped { joints } => {
                write!(f, "fault: torque clamp on {joints}")
            }
            SafetyEventKind::PolicySwapped {
                from_version,
                to_version,
            } => {
                write!(f, "policy v{from_version} → v{to_version}")
            }
        }
    }
}

/// Why [`SafetySupervisor::rearm`] refused.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum RearmError {
    /// Only damping can be re-armed.
    #[error("nothing to re-arm: the controller is in {0:?}")]
    NotDamping(ControlMode),
    /// The state is stale or absent; re-arming would start blind.
    #[error("no fresh state (last one {age_s:?} s ago)")]
    NoFreshState {
        /// Age of the last fresh state, if any.
        age_s: Option<f64>,
    },
}

/// The watchdog, mode machine, soft start, clamps and event record.
#[derive(Debug, Clone)]
pub struct SafetySupervisor {
    default_joint_pos_rad: [f32; NUM_JOINTS],
    joint_pos_limits_rad: [[f32; 2]; NUM_JOINTS],
    torque_limits_n_m: [f32; NUM_JOINTS],
    watchdog_timeout_s: f64,
    damping_kd_n_m_s_per_rad: f32,
    soft_start_duration_s: f64,
    soft_start_initial_kp_fraction: f32,
    mode: ControlMode,
    soft_start_begin_s: f64,
    soft_start_pose_rad: [f32; NUM_JOINTS],
    latest_state: Option<RobotLowState>,
    last_fresh_state_s: Option<f64>,
    reporting_invalid_state: bool,
    joints_limit_clamped: JointSet,
    joints_torque_clamped: JointSet,
    events: VecDeque<SafetyEvent>,
    dropped_events: u64,
}

impl RobotLowState {
    /// Why this state cannot be used, if it cannot.
    pub fn validate(&self) -> Result<(), InvalidState> {
        let finite = self
            .joint_pos_rad
            .iter()
            .chain(&self.joint_vel_rad_s)
            .chain(&self.imu_quaternion_wxyz)
            .chain(&self.imu_gyroscope_rad_s)
            .all(|v| v.is_finite());
        if !finite {
            return Err(InvalidState::NonFinite);
        }
        let norm_squared: f32 = self.imu_quaternion_wxyz.iter().map(|v| v * v).sum();
        if !(0.25..=2.25).contains(&norm_squared) {
            return Err(InvalidState::DegenerateQuaternion);
        }
        Ok(())
    }
}

impl SafetySupervisor {
    /// A supervisor waiting for its first state; `config` must have passed
    /// [`DeployConfig::validate`].
    pub fn new(config: &DeployConfig) -> Self {
        Self {
            default_joint_pos_rad: config.default_joint_pos_rad,
            joint_pos_limits_rad: config.joint_pos_limits_rad,
            torque_limits_n_m: config.torque_limits_n_m,
            watchdog_timeout_s: config.watchdog_timeout_s,
            damping_kd_n_m_s_per_rad: config.damping_kd_n_m_s_per_rad,
            soft_start_duration_s: config.soft_start_duration_s,
            soft_start_initial_kp_fraction: config.soft_start_initial_kp_fraction,
            mode: ControlMode::WaitingForState,
            soft_start_begin_s: 0.0,
            soft_start_pose_rad: config.default_joint_pos_rad,
            latest_state: None,
            last_fresh_state_s: None,
            reporting_invalid_state: false,
            joints_limit_clamped: JointSet::default(),
            joints_torque_clamped: JointSet::default(),
            events: VecDeque::new(),
            dropped_events: 0,
        }
    }

    /// The current mode.
    pub fn mode(&self) -> ControlMode {
        self.mode
    }

    /// The last valid state received.
    pub fn latest_state(&self) -> Option<&RobotLowState> {
        self.latest_state.as_ref()
    }

    /// Time since the last valid state, if any (s).
    pub fn state_age_s(&self, time_s: f64) -> Option<f64> {
        self.last_fresh_state_s.map(|t| time_s - t)
    }

    /// Records an event (bounded; see [`MAX_PENDING_EVENTS`]).
    pub fn record(&mut self, time_s: f64, kind: SafetyEventKind) {
        if self.events.len() >= MAX_PENDING_EVENTS {
            self.events.pop_front();
            self.dropped_events += 1;
        }
        self.events.push_back(SafetyEvent { time_s, kind });
    }

    /// Drains the recorded events, oldest first.
    pub fn take_events(&mut self) -> Vec<SafetyEvent> {
        self.events.drain(..).collect()
    }

    /// Events dropped because nobody drained them in time.
    pub fn dropped_events(&self) -> u64 {
        self.dropped_events
    }

    /// One control tick's bookkeeping: takes `state` (if one arrived since the last tick),
    /// starts the soft start on the first one, runs the watchdog and ends a finished soft
    /// start.
    pub fn observe(&mut self, time_s: f64, state: Option<&RobotLowState>) {
        if !time_s.is_finite() {
            self.trip(time_s, DampingCause::InvalidClock);
            return;
        }
        if let Some(state) = state {
            match state.validate() {
                Ok(()) => {
                    self.latest_state = Some(*state);
                    self.last_fresh_state_s = Some(time_s);
                    self.reporting_invalid_state = false;
                    if self.mode == ControlMode::WaitingForState {
                        self.begin_soft_start(time_s);
                    }
                }
                Err(reason) => {
                    if !self.reporting_invalid_state {
                        self.record(time_s, SafetyEventKind::InvalidState { reason });
                        self.reporting_invalid_state = true;
                    }
                }
            }
        }
        if matches!(self.mode, ControlMode::SoftStart | ControlMode::Policy) {
            if let Some(age_s) = self.state_age_s(time_s) {
                if age_s > self.watchdog_timeout_s {
                    self.trip(time_s, DampingCause::StaleState);
                }
            }
        }
        if self.mode == ControlMode::SoftStart && self.soft_start_fraction(time_s) >= 1.0 {
            self.mode = ControlMode::Policy;
            self.record(time_s, SafetyEventKind::PolicyEngaged);
        }
    }

    /// Enters latched damping for `cause` (an e-stop overrides an earlier cause).
    pub fn trip(&mut self, time_s: f64, cause: DampingCause) {
        let kind = match cause {
            DampingCause::StaleState => SafetyEventKind::StaleState {
                age_s: self.state_age_s(time_s).unwrap_or(f64::INFINITY),
            },
            DampingCause::EmergencyStop => SafetyEventKind::EmergencyStop,
            DampingCause::NonFiniteAction => SafetyEventKind::NonFiniteAction,
            DampingCause::InvalidClock => SafetyEventKind::InvalidClock,
        };
        match self.mode {
            ControlMode::Damping(DampingCause::EmergencyStop) => {}
            ControlMode::Damping(_) if cause != DampingCause::EmergencyStop => {}
            _ => {
                self.mode = ControlMode::Damping(cause);
                self.record(time_s, kind);
            }
        }
    }

    /// The e-stop input: latched damping until [`Self::rearm`].
    pub fn engage_emergency_stop(&mut self, time_s: f64) {
        self.trip(time_s, DampingCause::EmergencyStop);
    }

    /// Leaves damping through a new soft start from the measured pose.
    ///
    /// # Errors
    /// [`RearmError::NotDamping`] outside damping; [`RearmError::NoFreshState`] when the
    /// last valid state is older than the watchdog timeout.
    pub fn rearm(&mut self, time_s: f64) -> Result<(), RearmError> {
        if !matches!(self.mode, ControlMode::Damping(_)) {
            return Err(RearmError::NotDamping(self.mode));
        }
        let age_s = self.state_age_s(time_s);
        if !age_s.is_some_and(|age| age <= self.watchdog_timeout_s) {
            return Err(RearmError::NoFreshState { age_s });
        }
        self.record(time_s, SafetyEventKind::Rearmed);
        self.begin_soft_start(time_s);
        Ok(())
    }

    fn begin_soft_start(&mut self, time_s: f64) {
        self.mode = ControlMode::SoftStart;
        self.soft_start_begin_s = time_s;
        if let Some(state) = &self.latest_state {
            self.soft_start_pose_rad = state.joint_pos_rad;
        }
        self.record(time_s, SafetyEventKind::SoftStartBegun);
    }

    /// Soft-start progress α in [0, 1] at `time_s`.
    pub fn soft_start_fraction(&self, time_s: f64) -> f32 {
        ((time_s - self.soft_start_begin_s) / self.soft_start_duration_s).clamp(0.0, 1.0) as f32
    }

    /// Soft-start targets q*(α) = (1 − α)·q_start + α·q₀ and the ramped gain
    /// (f + (1 − f)·α)·`kp`, f = `soft_start_initial_kp_fraction`.
    pub fn soft_start_targets(&self, time_s: f64, kp_n_m_per_rad: f32) -> ([f32; NUM_JOINTS], f32) {
        let alpha = self.soft_start_fraction(time_s);
        let targets = std::array::from_fn(|j| {
            (1.0 - alpha) * self.soft_start_pose_rad[j] + alpha * self.default_joint_pos_rad[j]
        });
        let fraction = self.soft_start_initial_kp_fraction;
        (
            targets,
            (fraction + (1.0 - fraction) * alpha) * kp_n_m_per_rad,
        )
    }

    /// Clamps `targets_rad` to the joint ranges, then pulls each in so that the PD torque
    /// estimate τ = kp(q* − q) − kd·q̇ at the latest measured state stays within the joint's
    /// torque limit, i.e. q* ∈ q + [−τ_max + kd·q̇, τ_max + kd·q̇] / kp. The torque clamp
    /// comes last: it is what the actuators can bear. Records a clamp event when the set of
    /// clamped joints changes to a non-empty one.
    pub fn limit_targets(
        &mut self,
        time_s: f64,
        targets_rad: &mut [f32; NUM_JOINTS],
        kp_n_m_per_rad: f32,
        kd_n_m_s_per_rad: f32,
    ) {
        let mut limit_clamped = JointSet::default();
        let mut torque_clamped = JointSet::default();
        for (joint, target) in targets_rad.iter_mut().enumerate() {
            let [lower, upper] = self.joint_pos_limits_rad[joint];
            let clamped = target.clamp(lower, upper);
            if clamped != *target {
                limit_clamped.insert(joint);
                *target = clamped;
            }
            if let (Some(state), true) = (&self.latest_state, kp_n_m_per_rad > 0.0) {
                let q = state.joint_pos_rad[joint];
                let damping_n_m = kd_n_m_s_per_rad * state.joint_vel_rad_s[joint];
                let torque_max = self.torque_limits_n_m[joint];
                let low = q + (-torque_max + damping_n_m) / kp_n_m_per_rad;
                let high = q + (torque_max + damping_n_m) / kp_n_m_per_rad;
                let clamped = target.clamp(low, high);
                if clamped != *target {
                    torque_clamped.insert(joint);
                    *target = clamped;
                }
            }
        }
        if limit_clamped != self.joints_limit_clamped && !limit_clamped.is_empty() {
            self.record(
                time_s,
                SafetyEventKind::JointLimitClamped {
                    joints: limit_clamped,
                },
            );
        }
        if torque_clamped != self.joints_torque_clamped && !torque_clamped.is_empty() {
            self.record(
                time_s,
                SafetyEventKind::TorqueLimitClamped {
                    joints: torque_clamped,
                },
            );
        }
        self.joints_limit_clamped = limit_clamped;
        self.joints_torque_clamped = torque_clamped;
    }

    /// Damping commands: kp 0, kd `damping_kd_n_m_s_per_rad`, zero velocity target and
    /// torque; the position target is the measured one (ignored by the motor at kp 0).
    pub fn damping_commands(&self) -> [JointCommand; NUM_JOINTS] {
        std::array::from_fn(|joint| JointCommand {
            position_rad: self
                .latest_state
                .map_or(self.default_joint_pos_rad[joint], |s| {
                    s.joint_pos_rad[joint]
                }),
            velocity_rad_s: 0.0,
            kp_n_m_per_rad: 0.0,
            kd_n_m_s_per_rad: self.damping_kd_n_m_s_per_rad,
            torque_n_m: 0.0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn standing(config: &DeployConfig) -> RobotLowState {
        RobotLowState {
            joint_pos_rad: config.default_joint_pos_rad,
            joint_vel_rad_s: [0.0; NUM_JOINTS],
            imu_quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
            imu_gyroscope_rad_s: [0.0; 3],
        }
    }

    #[test]
    fn torque_clamp_by_hand() {
        let config = DeployConfig::default();
        let mut safety = SafetySupervisor::new(&config);
        let mut state = standing(&config);
        state.joint_pos_rad[2] = -1.5; // FR calf
        state.joint_vel_rad_s[2] = 10.0;
        state.joint_pos_rad[0] = 0.0; // FR hip
        safety.observe(0.0, Some(&state));
        let mut targets = config.default_joint_pos_rad;
        targets[0] = 0.9; // hip: τ = 20·0.9 = 18 N·m < 23.7: untouched
        targets[2] = -2.7; // calf: τ = 20·(−1.2) − 0.5·10 = −29 N·m < 45.43: untouched
        targets[1] = 3.4; // thigh, q = 0.8: τ = 20·2.6 = 52 > 23.7 → q* = 0.8 + 23.7/20 = 1.985
        safety.limit_targets(0.0, &mut targets, 20.0, 0.5);
        assert_eq!(targets[0], 0.9);
        assert_eq!(targets[2], -2.7);
        assert!((targets[1] - 1.985).abs() < 1e-5, "{}", targets[1]);
        // Calf at −3.0 is beyond its range −2.7227: clamped there, then τ = 20·(−1.2227) − 5
        // = −29.45 N·m: within limits.
        targets[2] = -3.0;
        targets[1] = 3.4;
        safety.limit_targets(0.01, &mut targets, 20.0, 0.5);
        assert!((targets[2] + 2.7227).abs() < 1e-6);
        let events = safety.take_events();
        let kinds: Vec<_> = events.iter().map(|e| e.kind).collect();
        assert_eq!(kinds[0], SafetyEventKind::SoftStartBegun);
        let torque = JointSet(0b10);
        assert_eq!(
            kinds[1],
            SafetyEventKind::TorqueLimitClamped { joints: torque }
        );
        assert_eq!(
            kinds[2],
            SafetyEventKind::JointLimitClamped {
                joints: JointSet(0b100)
            }
        );
        assert_eq!(
            kinds.len(),
            3,
            "unchanged torque set is not re-reported: {kinds:?}"
        );
        assert_eq!(torque.to_string(), "[FR_thigh]");
    }

    #[test]
    fn invalid_states_are_ignored_and_reported_once() {
        let config = DeployConfig::default();
        let mut safety = SafetySupervisor::new(&config);
        let mut bad = standing(&config);
        bad.joint_vel_rad_s[4] = f32::NAN;
        safety.observe(0.0, Some(&bad));
        safety.observe(0.005, Some(&bad));
        assert_eq!(safety.mode(), ControlMode::WaitingForState);
        let zero_quaternion = RobotLowState {
            imu_quaternion_wxyz: [0.0; 4],
            ..standing(&config)
        };
        assert_eq!(
            zero_quaternion.validate(),
            Err(InvalidState::DegenerateQuaternion)
        );
        let events = safety.take_events();
        assert_eq!(events.len(), 1);
        assert_eq!(
            events[0].kind,
            SafetyEventKind::InvalidState {
                reason: InvalidState::NonFinite
            }
        );
        assert!(events[0].kind.is_fault());
    }

    #[test]
    fn rearm_needs_damping_and_fresh_state() {
        let config = DeployConfig::default();
        let mut safety = SafetySupervisor::new(&config);
        assert_eq!(
            safety.rearm(0.0),
            Err(RearmError::NotDamping(ControlMode::WaitingForState))
        );
        safety.observe(0.0, Some(&standing(&config)));
        safety.engage_emergency_stop(0.01);
        safety.trip(0.02, DampingCause::StaleState);
        assert_eq!(
            safety.mode(),
            ControlMode::Damping(DampingCause::EmergencyStop),
            "e-stop is not overridden"
        );
        assert_eq!(
            safety.rearm(0.2),
            Err(RearmError::NoFreshState { age_s: Some(0.2) })
        );
        safety.observe(0.21, Some(&standing(&config)));
        assert_eq!(
            safety.mode(),
            ControlMode::Damping(DampingCause::EmergencyStop),
            "state alone does not re-arm"
        );
        assert_eq!(safety.rearm(0.22), Ok(()));
        assert_eq!(safety.mode(), ControlMode::SoftStart);
    }
}
