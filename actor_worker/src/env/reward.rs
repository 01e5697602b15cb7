//! Rewards: every term of the paper's Table I and eq. 8–10, one documented function each,
//! plus the two optional flat-ground aids of SPEC §9 (feet air time, base height).
//!
//! Each term function returns the *raw* value (before its weight). [`RewardTracker::compute`]
//! multiplies every raw value by its weight from [`RewardConfig`] and by the policy dt
//! (0.02 s, common practice, SPEC §5); the step reward is the sum of these weighted terms,
//! and each weighted term is also returned separately so that it can be summed per episode
//! and logged. Velocities are in the base frame unless a name says otherwise.

use crate::sim::{RobotState, BODY_PARTS, LEG_PARTS};
use common::config::RewardConfig;
use common::layout::{NUM_JOINTS, NUM_LEGS, POLICY_DT_S};

use super::command::Command;

/// Every reward term, in the order of the per-term arrays ([`TermValues`]). The names equal
/// the weight keys of the `[reward]` config section.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RewardTerm {
    /// Linear velocity tracking exp(−‖v_xy − v_cmd‖²/σ), Table I.
    TrackingLinVel,
    /// Yaw-rate tracking exp(−(ω_z − ω_cmd)²/σ), Table I.
    TrackingAngVel,
    /// Progress along the commanded direction, clamp(v_xy·v_cmd/‖v_cmd‖², 0, 1): not in
    /// Table I, off by default; unlike the exp kernel it pays a standing robot nothing.
    TrackingProgress,
    /// Leg collision count, eq. 8.
    CollisionLeg,
    /// Body collision force and state penalty, eq. 9.
    CollisionBody,
    /// Post-collision velocity reward, eq. 10.
    PostCollisionVelocity,
    /// Action rate ‖a_t − a_{t−1}‖².
    ActionRate,
    /// Action acceleration ‖a_t − 2a_{t−1} + a_{t−2}‖².
    ActionAcceleration,
    /// Joint torques ‖τ‖².
    JointTorques,
    /// Joint velocities ‖q̇‖².
    JointVelocities,
    /// Joint accelerations ‖q̈‖².
    JointAccelerations,
    /// Base roll/pitch rate ‖ω_xy‖².
    AngVelXy,
    /// Base vertical velocity v_z².
    LinVelZ,
    /// Tilt ‖g_xy‖² of the projected gravity.
    ProjectedGravityXy,
    /// Foot slip: Σ over feet in contact of ‖v_foot,xy‖².
    FootSlip,
    /// Feet air time (legged_gym), a flat-ground aid, off by default.
    FeetAirTime,
    /// Base height (h − h*)², a flat-ground aid, off by default.
    BaseHeight,
    /// 1 on the step an episode ends by a fall (not a time-out): the termination penalty
    /// (legged_gym, Isaac Lab), off by default.
    Termination,
}

/// Number of reward terms.
pub const NUM_REWARD_TERMS: usize = 18;

/// Raw or weighted values of all terms, indexed by `RewardTerm as usize`.
pub type TermValues = [f32; NUM_REWARD_TERMS];

impl RewardTerm {
    /// All terms in array order.
    pub const ALL: [RewardTerm; NUM_REWARD_TERMS] = [
        RewardTerm::TrackingLinVel,
        RewardTerm::TrackingAngVel,
        RewardTerm::TrackingProgress,
        RewardTerm::CollisionLeg,
        RewardTerm::CollisionBody,
        RewardTerm::PostCollisionVelocity,
        RewardTerm::ActionRate,
        RewardTerm::ActionAcceleration,
        RewardTerm::JointTorques,
        RewardTerm::JointVelocities,
        RewardTerm::JointAccelerations,
        RewardTerm::AngVelXy,
        RewardTerm::LinVelZ,
        RewardTerm::ProjectedGravityXy,
        RewardTerm::FootSlip,
        RewardTerm::FeetAirTime,
        RewardTerm::BaseHeight,
        RewardTerm::Termination,
    ];

    /// The term's name: its weight key in `[reward]` and its metric name in logs.
    pub const fn name(self) -> &'static str {
        match self {
            RewardTerm::TrackingLinVel => "tracking_lin_vel",
            RewardTerm::TrackingAngVel => "tracking_ang_vel",
            RewardTerm::TrackingProgress => "tracking_progress",
            RewardTerm::CollisionLeg => "collision_leg",
            RewardTerm::CollisionBody => "collision_body",
            RewardTerm::PostCollisionVelocity => "post_collision_velocity",
            RewardTerm::ActionRate => "action_rate",
            RewardTerm::ActionAcceleration => "action_acceleration",
            RewardTerm::JointTorques => "joint_torques",
            RewardTerm::JointVelocities => "joint_velocities",
            RewardTerm::JointAccelerations => "joint_accelerations",
            RewardTerm::AngVelXy => "ang_vel_xy",
            RewardTerm::LinVelZ => "lin_vel_z",
            RewardTerm::ProjectedGravityXy => "projected_gravity_xy",
            RewardTerm::FootSlip => "foot_slip",
            RewardTerm::FeetAirTime => "feet_air_time",
            RewardTerm::BaseHeight => "base_height",
            RewardTerm::Termination => "termination",
        }
    }

    /// A regularization penalty of the paper's §III-C 4 (joint and body motion): the terms
    /// [`common::curriculum::regularization_scale`] multiplies.
    pub const fn is_regularization(self) -> bool {
        matches!(
            self,
            RewardTerm::ActionRate
                | RewardTerm::ActionAcceleration
                | RewardTerm::JointTorques
                | RewardTerm::JointVelocities
                | RewardTerm::JointAccelerations
                | RewardTerm::AngVelXy
                | RewardTerm::LinVelZ
                | RewardTerm::ProjectedGravityXy
                | RewardTerm::FootSlip
        )
    }

    /// The term's weight in `config` (Table I for the paper's terms).
    pub fn weight(self, config: &RewardConfig) -> f32 {
        match self {
            RewardTerm::TrackingLinVel => config.tracking_lin_vel,
            RewardTerm::TrackingAngVel => config.tracking_ang_vel,
            RewardTerm::TrackingProgress => config.tracking_progress,
            RewardTerm::CollisionLeg => config.collision_leg,
            RewardTerm::CollisionBody => config.collision_body,
            RewardTerm::PostCollisionVelocity => config.post_collision_velocity,
            RewardTerm::ActionRate => config.action_rate,
            RewardTerm::ActionAcceleration => config.action_acceleration,
            RewardTerm::JointTorques => config.joint_torques,
            RewardTerm::JointVelocities => config.joint_velocities,
            RewardTerm::JointAccelerations => config.joint_accelerations,
            RewardTerm::AngVelXy => config.ang_vel_xy,
            RewardTerm::LinVelZ => config.lin_vel_z,
            RewardTerm::ProjectedGravityXy => config.projected_gravity_xy,
            RewardTerm::FootSlip => config.foot_slip,
            RewardTerm::FeetAirTime => config.feet_air_time,
            RewardTerm::BaseHeight => config.base_height,
            RewardTerm::Termination => config.termination,
        }
    }
}

/// Below this commanded planar speed (m/s) feet air time is not rewarded (legged_gym): a robot
/// told to stand should not be paid for stepping.
pub const FEET_AIR_TIME_MIN_COMMAND_M_S: f32 = 0.1;

fn squared_norm(values: &[f32]) -> f32 {
    values.iter().map(|v| v * v).sum()
}

fn horizontal_norm(vector: [f32; 3]) -> f32 {
    (vector[0] * vector[0] + vector[1] * vector[1]).sqrt()
}

/// Linear velocity tracking (Table I): exp(−‖v_xy − v_cmd‖²/σ), with v_xy the base linear
/// velocity in the base frame. The paper's exp(−4‖·‖²) is σ = 0.25.
pub fn tracking_lin_vel(base_lin_vel_m_s: [f32; 3], command: &Command, sigma: f32) -> f32 {
    let error_x = base_lin_vel_m_s[0] - command.lin_vel_xy_m_s[0];
    let error_y = base_lin_vel_m_s[1] - command.lin_vel_xy_m_s[1];
    (-(error_x * error_x + error_y * error_y) / sigma).exp()
}

/// Yaw-rate tracking (Table I): exp(−(ω_z − ω_cmd)²/σ), ω_z in the base frame.
pub fn tracking_ang_vel(base_ang_vel_rad_s: [f32; 3], command: &Command, sigma: f32) -> f32 {
    let error = base_ang_vel_rad_s[2] - command.ang_vel_z_rad_s;
    (-(error * error) / sigma).exp()
}

/// Below this commanded planar speed (m/s) there is no direction to progress along and
/// [`tracking_progress`] pays nothing.
pub const PROGRESS_MIN_COMMAND_M_S: f32 = 0.1;

/// Progress along the command: clamp(v_xy·v_cmd / ‖v_cmd‖², 0, 1), the share of the
/// commanded speed made good in the commanded direction (base frame), 1 at or above it, 0
/// standing or moving away (the post-collision term pays backing off). Not in Table I: the
/// exp kernel pays a standing robot exp(−4‖v_cmd‖²), 0.37 at 0.5 m/s, which outweighs the
/// collision penalties in front of a low tunnel (BENCHMARKS.md, issue 16). The goal-velocity
/// term of Extreme Parkour (Cheng et al., 2024), min(⟨v, d̂⟩, v_cmd), normalised by the
/// commanded speed so that slow and fast courses weigh alike.
pub fn tracking_progress(base_lin_vel_m_s: [f32; 3], command: &Command) -> f32 {
    let [command_x, command_y] = command.lin_vel_xy_m_s;
    let speed_squared = command_x * command_x + command_y * command_y;
    if speed_squared < PROGRESS_MIN_COMMAND_M_S * PROGRESS_MIN_COMMAND_M_S {
        return 0.0;
    }
    let along = base_lin_vel_m_s[0] * command_x + base_lin_vel_m_s[1] * command_y;
    (along / speed_squared).clamp(0.0, 1.0)
}

/// Whether a foot contact counts as a *collision* for eq. 8.
///
/// Feet touch the ground at every step of a normal gait, so a foot contact alone is not a
/// collision. A foot counts when it is in contact and its contact force points more than
/// `min_angle_from_vertical_rad` away from straight up (cos θ = f_z/‖f‖): a toe stubbed on a
/// stair riser, a foot pushing against a wall or pressed down by the ceiling. On flat ground
/// with friction μ ≤ 1 (Table III's upper bound) a supporting foot's force stays within
/// atan(μ) ≤ 45° of vertical, so the default 60° never flags normal walking. A contact that
/// transmits no force (speculative or grazing) is not a collision.
pub fn foot_is_colliding(
    in_contact: bool,
    contact_force_world_n: [f32; 3],
    min_angle_from_vertical_rad: f32,
) -> bool {
    let magnitude = squared_norm(&contact_force_world_n).sqrt();
    if !in_contact || magnitude <= f32::EPSILON {
        return false;
    }
    let cos_angle = contact_force_world_n[2] / magnitude;
    cos_angle < min_angle_from_vertical_rad.cos()
}

/// Leg collision penalty, eq. 8: Σ over the 4 legs of c_foot + c_thigh + c_calf (0…12).
/// Thigh and calf contacts always count; foot contacts count as [`foot_is_colliding`] says.
/// `leg_part_contacts` is ordered (foot, thigh, calf) per leg, as in [`RobotState`].
pub fn collision_leg(
    leg_part_contacts: &[[bool; LEG_PARTS]; NUM_LEGS],
    foot_contact_force_world_n: &[[f32; 3]; NUM_LEGS],
    foot_min_angle_from_vertical_rad: f32,
) -> f32 {
    let mut count = 0.0;
    for (parts, force) in leg_part_contacts.iter().zip(foot_contact_force_world_n) {
        if foot_is_colliding(parts[0], *force, foot_min_angle_from_vertical_rad) {
            count += 1.0;
        }
        count += f32::from(u8::from(parts[1])) + f32::from(u8::from(parts[2]));
    }
    count
}

/// Body collision penalty, eq. 9:
///
/// ```text
/// λ₁(1 − e^{−μ₁‖f_head^xy‖}) + λ₂(1 − e^{−μ₂‖f_base^xy‖}) + λ₃(1 − e^{−μ₃ Σ₄‖f_hip^xy‖})
///   + c_head + c_base + Σ₄ c_hip
/// ```
///
/// Forces are the world-frame contact forces on head, base and the 4 hips (the horizontal
/// part is world x, y), in [`common::layout::COLLISION_NAMES`] order; `lambda` and
/// `mu_per_n` are (head, base, hips).
pub fn collision_body(
    body_contact_force_world_n: &[[f32; 3]; BODY_PARTS],
    body_collisions: &[bool; BODY_PARTS],
    lambda: [f32; 3],
    mu_per_n: [f32; 3],
) -> f32 {
    let head_force_n = horizontal_norm(body_contact_force_world_n[0]);
    let base_force_n = horizontal_norm(body_contact_force_world_n[1]);
    let hips_force_n: f32 = body_contact_force_world_n[2..]
        .iter()
        .map(|f| horizontal_norm(*f))
        .sum();
    let force_terms = lambda[0] * (1.0 - (-mu_per_n[0] * head_force_n).exp())
        + lambda[1] * (1.0 - (-mu_per_n[1] * base_force_n).exp())
        + lambda[2] * (1.0 - (-mu_per_n[2] * hips_force_n).exp());
    let states: f32 = body_collisions
        .iter()
        .map(|&c| f32::from(u8::from(c)))
        .sum();
    force_terms + states
}

/// Post-collision velocity reward, eq. 10: −v_xy · v_xy^cmd while the window
/// t_stuck < t < t_escape + Δt_PCV is open (see [`PostCollisionWindow`]), else 0. Positive
/// when the robot backs away from the commanded direction. As in the paper (and SPEC §5) the
/// product is with the command vector, not its direction, so it scales with the command.
pub fn post_collision_velocity(
    base_lin_vel_m_s: [f32; 3],
    command: &Command,
    window_open: bool,
) -> f32 {
    if !window_open {
        return 0.0;
    }
    -(base_lin_vel_m_s[0] * command.lin_vel_xy_m_s[0]
        + base_lin_vel_m_s[1] * command.lin_vel_xy_m_s[1])
}

/// Whether the robot is *stuck* for eq. 10: a body collision (head, base or a hip) is
/// happening and the base speed along the command direction is below
/// `progress_ratio` × the commanded speed. A zero linear command is never stuck.
pub fn is_stuck(
    body_collisions: &[bool; BODY_PARTS],
    base_lin_vel_m_s: [f32; 3],
    command: &Command,
    progress_ratio: f32,
) -> bool {
    let command_speed = command.lin_speed_m_s();
    if command_speed <= 0.0 || !body_collisions.iter().any(|&c| c) {
        return false;
    }
    let progress_m_s = (base_lin_vel_m_s[0] * command.lin_vel_xy_m_s[0]
        + base_lin_vel_m_s[1] * command.lin_vel_xy_m_s[1])
        / command_speed;
    progress_m_s < progress_ratio * command_speed
}

/// The time window of eq. 10: opens when the robot gets stuck ([`is_stuck`]), stays open
/// while it is stuck, and closes `escape_s` after the first step at which it is no longer
/// stuck (t_escape). With dt = 0.02 s and Δt = 0.04 s that is the escape step and the one
/// after it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PostCollisionWindow {
    was_stuck: bool,
    since_escape_s: f32,
}

impl Default for PostCollisionWindow {
    fn default() -> Self {
        Self {
            was_stuck: false,
            since_escape_s: f32::INFINITY,
        }
    }
}

impl PostCollisionWindow {
    /// Advances the window by one policy step of `dt_s`; returns whether it is open now.
    pub fn update(&mut self, stuck_now: bool, escape_s: f32, dt_s: f32) -> bool {
        if stuck_now {
            self.was_stuck = true;
            self.since_escape_s = 0.0;
            return true;
        }
        if self.was_stuck {
            // This step is t_escape.
            self.was_stuck = false;
            self.since_escape_s = 0.0;
        } else {
            self.since_escape_s += dt_s;
        }
        // Tolerance so that 0.02 + 0.02 counts as reaching 0.04 in f32.
        self.since_escape_s < escape_s - 1e-6
    }
}

/// Action rate penalty: ‖a_t − a_{t−1}‖².
pub fn action_rate(action: &[f32; NUM_JOINTS], last_action: &[f32; NUM_JOINTS]) -> f32 {
    action
        .iter()
        .zip(last_action)
        .map(|(a, b)| (a - b) * (a - b))
        .sum()
}

/// Action acceleration penalty: ‖a_t − 2a_{t−1} + a_{t−2}‖² (second difference).
pub fn action_acceleration(
    action: &[f32; NUM_JOINTS],
    last_action: &[f32; NUM_JOINTS],
    second_last_action: &[f32; NUM_JOINTS],
) -> f32 {
    (0..NUM_JOINTS)
        .map(|j| {
            let second_difference = action[j] - 2.0 * last_action[j] + second_last_action[j];
            second_difference * second_difference
        })
        .sum()
}

/// Joint torque penalty: ‖τ‖² (N²·m²), the torques of the last physics substep.
pub fn joint_torques(joint_torque_n_m: &[f32; NUM_JOINTS]) -> f32 {
    squared_norm(joint_torque_n_m)
}

/// Joint velocity penalty: ‖q̇‖² (rad²/s²).
pub fn joint_velocities(joint_vel_rad_s: &[f32; NUM_JOINTS]) -> f32 {
    squared_norm(joint_vel_rad_s)
}

/// Joint acceleration penalty: ‖(q̇_t − q̇_{t−1})/dt‖² with dt the policy step (legged_gym).
pub fn joint_accelerations(
    joint_vel_rad_s: &[f32; NUM_JOINTS],
    last_joint_vel_rad_s: &[f32; NUM_JOINTS],
    dt_s: f32,
) -> f32 {
    joint_vel_rad_s
        .iter()
        .zip(last_joint_vel_rad_s)
        .map(|(v, last)| {
            let acceleration = (v - last) / dt_s;
            acceleration * acceleration
        })
        .sum()
}

/// Roll/pitch rate penalty: ω_x² + ω_y² in the base frame.
pub fn ang_vel_xy(base_ang_vel_rad_s: [f32; 3]) -> f32 {
    base_ang_vel_rad_s[0] * base_ang_vel_rad_s[0] + base_ang_vel_rad_s[1] * base_ang_vel_rad_s[1]
}

/// Vertical velocity penalty: v_z² in the base frame.
pub fn lin_vel_z(base_lin_vel_m_s: [f32; 3]) -> f32 {
    base_lin_vel_m_s[2] * base_lin_vel_m_s[2]
}

/// Tilt penalty: g_x² + g_y² of the gravity direction in the base frame (0 when level).
pub fn projected_gravity_xy(projected_gravity: [f32; 3]) -> f32 {
    projected_gravity[0] * projected_gravity[0] + projected_gravity[1] * projected_gravity[1]
}

/// Foot slip penalty: Σ over feet in contact of ‖v_foot,xy‖² (world-frame horizontal foot
/// velocity, m²/s²). `foot_contacts` is the foot entry of each leg's contact flags.
pub fn foot_slip(
    foot_contacts: [bool; NUM_LEGS],
    foot_velocity_world_m_s: &[[f32; 3]; NUM_LEGS],
) -> f32 {
    foot_contacts
        .iter()
        .zip(foot_velocity_world_m_s)
        .filter(|(&contact, _)| contact)
        .map(|(_, v)| v[0] * v[0] + v[1] * v[1])
        .sum()
}

/// Per-foot air-time bookkeeping for [`feet_air_time`] (legged_gym's `feet_air_time`,
/// `last_contacts` and the filtered contact that hides one-step contact flicker).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FeetAirTimeState {
    air_time_s: [f32; NUM_LEGS],
    last_contacts: [bool; NUM_LEGS],
}

impl FeetAirTimeState {
    /// Advances by one step of `dt_s` with this step's foot contacts; returns, per foot, the
    /// air time just ended by a touchdown (0 for feet that did not touch down this step).
    pub fn update(&mut self, foot_contacts: [bool; NUM_LEGS], dt_s: f32) -> [f32; NUM_LEGS] {
        let mut touchdown_air_time_s = [0.0; NUM_LEGS];
        for leg in 0..NUM_LEGS {
            let filtered_contact = foot_contacts[leg] || self.last_contacts[leg];
            self.last_contacts[leg] = foot_contacts[leg];
            self.air_time_s[leg] += dt_s;
            let first_contact = filtered_contact && self.air_time_s[leg] > dt_s;
            if first_contact {
                touchdown_air_time_s[leg] = self.air_time_s[leg];
            }
            if filtered_contact {
                self.air_time_s[leg] = 0.0;
            }
        }
        touchdown_air_time_s
    }
}

/// Feet air time (legged_gym, not in Table I): Σ over feet touching down this step of
/// (t_air − t_target), zero when the commanded planar speed is below
/// [`FEET_AIR_TIME_MIN_COMMAND_M_S`]. Rewards long steps; a positive weight turns it on.
pub fn feet_air_time(
    touchdown_air_time_s: [f32; NUM_LEGS],
    target_s: f32,
    command: &Command,
) -> f32 {
    if command.lin_speed_m_s() <= FEET_AIR_TIME_MIN_COMMAND_M_S {
        return 0.0;
    }
    touchdown_air_time_s
        .iter()
        .filter(|&&t| t > 0.0)
        .map(|t| t - target_s)
        .sum()
}

/// Base height (legged_gym, not in Table I): (h − h*)² with h the base height above the
/// terrain under the base. A negative weight turns it on.
pub fn base_height(base_height_m: f32, target_m: f32) -> f32 {
    (base_height_m - target_m) * (base_height_m - target_m)
}

/// What one step's rewards are computed from: the world's state after the step, converted to
/// the base frame where the terms need it, and the actions around it.
#[derive(Debug, Clone, Copy)]
pub struct RewardInputs<'a> {
    /// The robot after the step.
    pub state: &'a RobotState,
    /// Base linear velocity in the base frame (m/s).
    pub base_lin_vel_m_s: [f32; 3],
    /// Base angular velocity in the base frame (rad/s).
    pub base_ang_vel_rad_s: [f32; 3],
    /// Gravity direction in the base frame (unit vector).
    pub projected_gravity: [f32; 3],
    /// Base height above the terrain under the base (m).
    pub base_height_m: f32,
    /// The command the step was taken under.
    pub command: &'a Command,
    /// a_t, the (clipped) action of this step.
    pub action: &'a [f32; NUM_JOINTS],
    /// Whether the episode ends at this step by a fall or flip (not by time-out).
    pub terminated: bool,
}

/// Per-environment reward memory: past actions and joint velocities, the eq. 10 window and
/// feet air times. Reset with [`RewardTracker::reset`] at every episode start.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RewardTracker {
    last_action: [f32; NUM_JOINTS],
    second_last_action: [f32; NUM_JOINTS],
    last_joint_vel_rad_s: [f32; NUM_JOINTS],
    post_collision: PostCollisionWindow,
    feet: FeetAirTimeState,
}

impl RewardTracker {
    /// Clears the memory for a new episode: past actions zero (legged_gym), the last joint
    /// velocity taken from the reset state, eq. 10 window closed, feet air times zero.
    pub fn reset(&mut self, joint_vel_rad_s: &[f32; NUM_JOINTS]) {
        *self = Self {
            last_joint_vel_rad_s: *joint_vel_rad_s,
            ..Self::default()
        };
    }

    /// a_{t−1}: the action of the previous step (the "last action" of o_p before this step).
    pub fn last_action(&self) -> &[f32; NUM_JOINTS] {
        &self.last_action
    }

    /// Computes every term for one step, writes the weighted, dt-scaled values into
    /// `weighted_terms` (regularization terms also times `regularization_scale`, the
    /// curriculum's [`common::curriculum::regularization_scale`]) and returns their sum (the step
    /// reward), clipped at zero with `only_positive_rewards` (the terms themselves stay
    /// unclipped). Then shifts the memory (a_{t−1} ← a_t, q̇_{t−1} ← q̇_t).
    pub fn compute(
        &mut self,
        inputs: &RewardInputs<'_>,
        config: &RewardConfig,
        regularization_scale: f32,
        weighted_terms: &mut TermValues,
    ) -> f32 {
        let dt_s = POLICY_DT_S;
        let state = inputs.state;
        let foot_contacts = std::array::from_fn(|leg| state.leg_part_contacts[leg][0]);

        let stuck = is_stuck(
            &state.body_collisions,
            inputs.base_lin_vel_m_s,
            inputs.command,
            config.post_collision_stuck_progress_ratio,
        );
        let window_open = self
            .post_collision
            .update(stuck, config.post_collision_escape_s, dt_s);
        let touchdown_air_time_s = self.feet.update(foot_contacts, dt_s);

        let mut raw = [0.0; NUM_REWARD_TERMS];
        raw[RewardTerm::TrackingLinVel as usize] = tracking_lin_vel(
            inputs.base_lin_vel_m_s,
            inputs.command,
            config.tracking_sigma,
        );
        raw[RewardTerm::TrackingAngVel as usize] = tracking_ang_vel(
            inputs.base_ang_vel_rad_s,
            inputs.command,
            config.tracking_sigma,
        );
        raw[RewardTerm::TrackingProgress as usize] =
            tracking_progress(inputs.base_lin_vel_m_s, inputs.command);
        raw[RewardTerm::CollisionLeg as usize] = collision_leg(
            &state.leg_part_contacts,
            &state.foot_contact_force_world_n,
            config.foot_collision_min_angle_rad,
        );
        raw[RewardTerm::CollisionBody as usize] = collision_body(
            &state.body_contact_force_world_n,
            &state.body_collisions,
            config.collision_force_lambda,
            config.collision_force_mu_per_n,
        );
        raw[RewardTerm::PostCollisionVelocity as usize] =
            post_collision_velocity(inputs.base_lin_vel_m_s, inputs.command, window_open);
        raw[RewardTerm::ActionRate as usize] = action_rate(inputs.action, &self.last_action);
        raw[RewardTerm::ActionAcceleration as usize] =
            action_acceleration(inputs.action, &self.last_action, &self.second_last_action);
        raw[RewardTerm::JointTorques as usize] = joint_torques(&state.joint_torque_n_m);
        raw[RewardTerm::JointVelocities as usize] = joint_velocities(&state.joint_vel_rad_s);
        raw[RewardTerm::JointAccelerations as usize] =
            joint_accelerations(&state.joint_vel_rad_s, &self.last_joint_vel_rad_s, dt_s);
        raw[RewardTerm::AngVelXy as usize] = ang_vel_xy(inputs.base_ang_vel_rad_s);
        raw[RewardTerm::LinVelZ as usize] = lin_vel_z(inputs.base_lin_vel_m_s);
        raw[RewardTerm::ProjectedGravityXy as usize] =
            projected_gravity_xy(inputs.projected_gravity);
        raw[RewardTerm::FootSlip as usize] =
            foot_slip(foot_contacts, &state.foot_velocity_world_m_s);
        raw[RewardTerm::FeetAirTime as usize] = feet_air_time(
            touchdown_air_time_s,
            config.feet_air_time_target_s,
            inputs.command,
        );
        raw[RewardTerm::BaseHeight as usize] =
            base_height(inputs.base_height_m, config.base_height_target_m);
        raw[RewardTerm::Termination as usize] = f32::from(u8::from(inputs.terminated));

        let mut total = 0.0;
        for (term, (weighted, value)) in RewardTerm::ALL
            .iter()
            .zip(weighted_terms.iter_mut().zip(raw))
        {
            let scale = if term.is_regularization() {
                regularization_scale
            } else {
                1.0
            };
            *weighted = term.weight(config) * scale * value * dt_s;
            total += *weighted;
        }

        self.second_last_action = self.last_action;
        self.last_action = *inputs.action;
        self.last_joint_vel_rad_s = state.joint_vel_rad_s;
        if config.only_positive_rewards {
            total.max(0.0)
        } else {
            total
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOLERANCE: f32 = 1e-5;

    fn close(actual: f32, expected: f32) {
        assert!(
            (actual - expected).abs() <= TOLERANCE * expected.abs().max(1.0),
            "{actual} != {expected}"
        );
    }

    /// The reward inputs of a level robot at rest 0.3 m high, under `command`, acting `action`.
    fn at_rest<'a>(
        state: &'a RobotState,
        command: &'a Command,
        action: &'a [f32; NUM_JOINTS],
        terminated: bool,
    ) -> RewardInputs<'a> {
        RewardInputs {
            state,
            base_lin_vel_m_s: [0.0; 3],
            base_ang_vel_rad_s: [0.0; 3],
            projected_gravity: [0.0, 0.0, -1.0],
            base_height_m: 0.3,
            command,
            action,
            terminated,
        }
    }

    fn command(vx: f32, vy: f32, wz: f32) -> Command {
        Command {
            lin_vel_xy_m_s: [vx, vy],
            ang_vel_z_rad_s: wz,
        }
    }

    #[test]
    fn term_names_match_config_keys_and_array_order() {
        for (index, term) in RewardTerm::ALL.iter().enumerate() {
            assert_eq!(*term as usize, index);
        }
        let config = toml::Value::try_from(RewardConfig::default()).expect("serialises");
        let table = config.as_table().expect("a table");
        for term in RewardTerm::ALL {
            let Some(weight) = table.get(term.name()).and_then(toml::Value::as_float) else {
                panic!("no weight key {}", term.name());
            };
            close(weight as f32, term.weight(&RewardConfig::default()));
        }
    }

    #[test]
    fn tracking_lin_vel_is_exp_of_minus_four_squared_error() {
        // error (0.5, −0.5): ‖e‖² = 0.5, exp(−0.5/0.25) = exp(−2).
        close(
            tracking_lin_vel([1.0, 0.0, 0.3], &command(0.5, 0.5, 0.0), 0.25),
            (-2.0f32).exp(),
        );
        close(
            tracking_lin_vel([0.5, 0.5, 9.0], &command(0.5, 0.5, 0.0), 0.25),
            1.0,
        );
    }

    #[test]
    fn tracking_progress_pays_the_share_of_the_command_made_good() {
        let backward = command(-0.5, 0.0, 0.0);
        // Standing earns nothing, however small the command (the exp kernel pays 0.37 here).
        close(tracking_progress([0.0; 3], &backward), 0.0);
        // Half the commanded speed, sideways slip ignored, z ignored.
        close(tracking_progress([-0.25, 0.4, 3.0], &backward), 0.5);
        // At or past the command: 1; away from it: 0.
        close(tracking_progress([-0.9, 0.0, 0.0], &backward), 1.0);
        close(tracking_progress([0.3, 0.0, 0.0], &backward), 0.0);
        // Diagonal command: v = v_cmd gives 1, v ⟂ v_cmd gives 0.
        close(
            tracking_progress([0.3, 0.4, 0.0], &command(0.3, 0.4, 0.0)),
            1.0,
        );
        close(
            tracking_progress([0.4, -0.3, 0.0], &command(0.3, 0.4, 0.0)),
            0.0,
        );
        // No command, no direction: nothing.
        close(
            tracking_progress([1.0, 0.0, 0.0], &command(0.05, 0.0, 0.0)),
            0.0,
        );
    }

    #[test]
    fn tracking_ang_vel_uses_yaw_rate_only() {
        // error 0.5: exp(−0.25/0.25) = exp(−1); roll/pitch rates ignored.
        close(
            tracking_ang_vel([3.0, -2.0, 1.0], &command(0.0, 0.0, 0.5), 0.25),
            (-1.0f32).exp(),
        );
    }

    #[test]
    fn foot_contact_counts_only_when_its_force_is_far_from_vertical() {
        let sixty_degrees = 60f32.to_radians();
        // Standing: force straight up.
        assert!(!foot_is_colliding(true, [0.0, 0.0, 40.0], sixty_degrees));
        // Friction at μ = 1: 45° from vertical, normal walking.
        assert!(!foot_is_colliding(true, [30.0, 0.0, 30.0], sixty_degrees));
        // Stair riser: mostly horizontal, 76° from vertical.
        assert!(foot_is_colliding(true, [40.0, 0.0, 10.0], sixty_degrees));
        // Pressed down by the ceiling.
        assert!(foot_is_colliding(true, [0.0, 0.0, -20.0], sixty_degrees));
        // No contact flag, or no force: not a collision.
        assert!(!foot_is_colliding(false, [40.0, 0.0, 0.0], sixty_degrees));
        assert!(!foot_is_colliding(true, [0.0, 0.0, 0.0], sixty_degrees));
    }

    #[test]
    fn collision_leg_counts_feet_thighs_and_calves() {
        let mut contacts = [[false; LEG_PARTS]; NUM_LEGS];
        let mut forces = [[0.0, 0.0, 50.0]; NUM_LEGS];
        for leg in &mut contacts {
            leg[0] = true; // all four feet on the ground: no collision
        }
        close(collision_leg(&contacts, &forces, 60f32.to_radians()), 0.0);
        contacts[0][1] = true; // FR thigh
        contacts[2][2] = true; // RR calf
        contacts[3][1] = true; // RL thigh and calf
        contacts[3][2] = true;
        forces[1] = [50.0, 0.0, 5.0]; // FL foot against a riser
        close(collision_leg(&contacts, &forces, 60f32.to_radians()), 5.0);
    }

    #[test]
    fn collision_body_adds_force_terms_and_states() {
        let mut forces = [[0.0; 3]; BODY_PARTS];
        forces[0] = [3.0, 4.0, 100.0]; // head: ‖f_xy‖ = 5 N (z ignored)
        forces[2] = [6.0, 0.0, 0.0]; // FR hip 6 N
        forces[5] = [0.0, -4.0, 0.0]; // RL hip 4 N → hips Σ = 10 N
        let collisions = [true, false, true, false, false, true];
        let lambda = [1.0, 2.0, 0.5];
        let mu = [0.1, 0.05, 0.2];
        let expected = 1.0 * (1.0 - (-0.5f32).exp()) + 0.0 + 0.5 * (1.0 - (-2.0f32).exp()) + 3.0;
        close(collision_body(&forces, &collisions, lambda, mu), expected);
        close(
            collision_body(&[[0.0; 3]; BODY_PARTS], &[false; BODY_PARTS], lambda, mu),
            0.0,
        );
    }

    #[test]
    fn post_collision_velocity_rewards_backing_away_inside_the_window() {
        let forward = command(0.8, 0.0, 0.0);
        // Backing at 0.3 m/s against a 0.8 m/s command: 0.24.
        close(
            post_collision_velocity([-0.3, 0.1, 0.0], &forward, true),
            0.24,
        );
        close(
            post_collision_velocity([-0.3, 0.1, 0.0], &forward, false),
            0.0,
        );
    }

    #[test]
    fn stuck_needs_a_body_collision_and_no_progress() {
        let forward = command(1.0, 0.0, 0.0);
        let head = [true, false, false, false, false, false];
        assert!(is_stuck(&head, [0.1, 0.0, 0.0], &forward, 0.2));
        assert!(!is_stuck(&head, [0.5, 0.0, 0.0], &forward, 0.2));
        assert!(!is_stuck(
            &[false; BODY_PARTS],
            [0.0, 0.0, 0.0],
            &forward,
            0.2
        ));
        assert!(!is_stuck(
            &head,
            [0.0, 0.0, 0.0],
            &command(0.0, 0.0, 1.0),
            0.2
        ));
        // Lateral command: progress is measured along y.
        assert!(!is_stuck(
            &head,
            [0.0, -0.4, 0.0],
            &command(0.0, -0.5, 0.0),
            0.2
        ));
    }

    #[test]
    fn post_collision_window_stays_open_until_escape_plus_delta() {
        let mut window = PostCollisionWindow::default();
        let (escape_s, dt_s) = (0.04, 0.02);
        assert!(!window.update(false, escape_s, dt_s));
        assert!(window.update(true, escape_s, dt_s)); // stuck
        assert!(window.update(true, escape_s, dt_s));
        assert!(window.update(false, escape_s, dt_s)); // t_escape
        assert!(window.update(false, escape_s, dt_s)); // t_escape + 0.02
        assert!(!window.update(false, escape_s, dt_s)); // t_escape + 0.04: closed
        assert!(!window.update(false, escape_s, dt_s));
        assert!(window.update(true, escape_s, dt_s)); // stuck again
    }

    #[test]
    fn action_rate_and_acceleration_are_first_and_second_differences() {
        let mut a = [0.0; NUM_JOINTS];
        let mut a1 = [0.0; NUM_JOINTS];
        let mut a2 = [0.0; NUM_JOINTS];
        a[0] = 1.0;
        a1[0] = 0.5;
        a2[0] = 0.5;
        a[5] = -1.0;
        a1[5] = 1.0;
        a2[5] = 2.0;
        // Rate: 0.5² + 2² = 4.25. Acceleration: (1 − 1 + 0.5)² + (−1 − 2 + 2)² = 1.25.
        close(action_rate(&a, &a1), 4.25);
        close(action_acceleration(&a, &a1, &a2), 1.25);
    }

    #[test]
    fn joint_terms_are_squared_norms() {
        let mut torque = [0.0; NUM_JOINTS];
        torque[2] = 10.0;
        torque[11] = -5.0;
        close(joint_torques(&torque), 125.0);
        let mut velocity = [1.0; NUM_JOINTS];
        close(joint_velocities(&velocity), 12.0);
        let last = velocity;
        velocity[3] = 1.2; // Δq̇ = 0.2 over 0.02 s = 10 rad/s²
        close(joint_accelerations(&velocity, &last, 0.02), 100.0);
    }

    #[test]
    fn base_motion_terms() {
        close(ang_vel_xy([0.3, -0.4, 5.0]), 0.25);
        close(lin_vel_z([5.0, 5.0, -0.5]), 0.25);
        close(projected_gravity_xy([0.6, 0.0, -0.8]), 0.36);
    }

    #[test]
    fn foot_slip_counts_feet_in_contact_only() {
        let velocity = [
            [0.3, 0.4, 1.0],
            [1.0, 0.0, 0.0],
            [0.0, 0.2, 0.0],
            [5.0, 5.0, 5.0],
        ];
        close(
            foot_slip([true, false, true, false], &velocity),
            0.25 + 0.04,
        );
    }

    #[test]
    fn feet_air_time_rewards_touchdowns_after_long_swings() {
        let mut feet = FeetAirTimeState::default();
        let dt_s = 0.02;
        let mut touchdowns = [0.0; NUM_LEGS];
        // Foot 0 in the air for 30 steps then lands; foot 1 always on the ground.
        for _ in 0..30 {
            touchdowns = feet.update([false, true, false, false], dt_s);
            assert_eq!(touchdowns[1], 0.0);
        }
        assert_eq!(touchdowns, [0.0; NUM_LEGS]);
        touchdowns = feet.update([true, true, false, false], dt_s);
        close(touchdowns[0], 0.62); // 31 steps of 0.02 s
        assert_eq!(touchdowns[1], 0.0);
        close(
            feet_air_time(touchdowns, 0.5, &command(0.5, 0.0, 0.0)),
            0.12,
        );
        close(
            feet_air_time(touchdowns, 0.5, &command(0.05, 0.0, 0.0)),
            0.0,
        );
        // The next step the foot is still down: no second reward.
        assert_eq!(feet.update([true, true, false, false], dt_s)[0], 0.0);
    }

    #[test]
    fn only_positive_rewards_clips_the_sum_not_the_terms() {
        let state = RobotState {
            base_orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            ..RobotState::default()
        };
        // Far off the command and tumbling: the penalties outweigh the tracking terms.
        let cmd = command(1.0, 0.0, 1.0);
        let action = [3.0; NUM_JOINTS];
        let inputs = RewardInputs {
            state: &state,
            base_lin_vel_m_s: [-1.0, 0.0, 2.0],
            base_ang_vel_rad_s: [3.0, 3.0, -1.0],
            projected_gravity: [0.7, 0.0, -0.7],
            base_height_m: 0.3,
            command: &cmd,
            action: &action,
            terminated: false,
        };
        let mut weighted = [0.0; NUM_REWARD_TERMS];
        let unclipped = RewardConfig {
            only_positive_rewards: false,
            ..RewardConfig::paper()
        };
        let raw_total = RewardTracker::default().compute(&inputs, &unclipped, 1.0, &mut weighted);
        assert!(raw_total < 0.0, "{raw_total}");
        close(raw_total, weighted.iter().sum());
        let clipping = RewardConfig {
            only_positive_rewards: true,
            ..RewardConfig::paper()
        };
        let clipped = RewardTracker::default().compute(&inputs, &clipping, 1.0, &mut weighted);
        assert_eq!(clipped, 0.0);
        close(weighted.iter().sum(), raw_total);
    }

    #[test]
    fn base_height_is_squared_error() {
        close(base_height(0.25, 0.30), 0.0025);
    }

    #[test]
    fn tracker_weights_scale_by_dt_and_remembers_actions() {
        let config = RewardConfig::paper();
        let mut tracker = RewardTracker::default();
        let mut state = RobotState {
            base_orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            ..RobotState::default()
        };
        state.joint_vel_rad_s[0] = 2.0;
        tracker.reset(&[0.0; NUM_JOINTS]);
        let cmd = command(0.0, 0.0, 0.0);
        let mut action = [0.0; NUM_JOINTS];
        action[0] = 1.0;
        let inputs = at_rest(&state, &cmd, &action, false);
        let mut weighted = [0.0; NUM_REWARD_TERMS];
        let total = tracker.compute(&inputs, &config, 1.0, &mut weighted);
        let dt = POLICY_DT_S;
        close(weighted[RewardTerm::TrackingLinVel as usize], 1.0 * dt);
        close(weighted[RewardTerm::TrackingAngVel as usize], 0.8 * dt);
        close(weighted[RewardTerm::ActionRate as usize], -0.06 * dt);
        close(
            weighted[RewardTerm::ActionAcceleration as usize],
            -0.05 * dt,
        );
        close(
            weighted[RewardTerm::JointVelocities as usize],
            -6e-4 * 4.0 * dt,
        );
        close(
            weighted[RewardTerm::JointAccelerations as usize],
            -2e-7 * 10_000.0 * dt,
        );
        close(total, weighted.iter().sum());
        assert_eq!(tracker.last_action(), &action);
        // Second step with the same action: rate 0, acceleration (1 − 2 + 0)² = 1.
        tracker.compute(&inputs, &config, 1.0, &mut weighted);
        close(weighted[RewardTerm::ActionRate as usize], 0.0);
        close(
            weighted[RewardTerm::ActionAcceleration as usize],
            -0.05 * dt,
        );
        close(weighted[RewardTerm::JointAccelerations as usize], 0.0);
    }

    #[test]
    fn a_fall_costs_the_termination_weight_times_dt_once() {
        let state = RobotState {
            base_orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            ..RobotState::default()
        };
        let cmd = command(0.0, 0.0, 0.0);
        let action = [0.0; NUM_JOINTS];
        let config = RewardConfig {
            termination: -200.0,
            ..RewardConfig::paper()
        };
        let reward = |terminated: bool, regularization_scale: f32| {
            let inputs = at_rest(&state, &cmd, &action, terminated);
            let mut weighted = [0.0; NUM_REWARD_TERMS];
            let total = RewardTracker::default().compute(
                &inputs,
                &config,
                regularization_scale,
                &mut weighted,
            );
            (total, weighted[RewardTerm::Termination as usize])
        };
        let (living, living_term) = reward(false, 1.0);
        let (falling, falling_term) = reward(true, 1.0);
        assert_eq!(living_term, 0.0);
        close(falling_term, -200.0 * POLICY_DT_S);
        close(falling - living, -4.0);
        // Not a regularization term: the curriculum's scale leaves it whole.
        assert!(!RewardTerm::Termination.is_regularization());
        close(reward(true, 0.1).1, -4.0);
    }

    #[test]
    fn the_regularization_scale_multiplies_only_the_regularization_terms() {
        let mut state = RobotState {
            base_orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            ..RobotState::default()
        };
        state.joint_vel_rad_s[0] = 2.0;
        state.body_collisions[1] = true;
        let cmd = command(0.5, 0.0, 0.0);
        let action = [1.0; NUM_JOINTS];
        let inputs = RewardInputs {
            state: &state,
            base_lin_vel_m_s: [0.2, 0.0, 0.3],
            base_ang_vel_rad_s: [0.5, 0.0, 0.0],
            projected_gravity: [0.1, 0.0, -0.99],
            base_height_m: 0.3,
            command: &cmd,
            action: &action,
            terminated: false,
        };
        let config = RewardConfig::paper();
        let mut full = [0.0; NUM_REWARD_TERMS];
        let mut scaled = [0.0; NUM_REWARD_TERMS];
        RewardTracker::default().compute(&inputs, &config, 1.0, &mut full);
        let total = RewardTracker::default().compute(&inputs, &config, 0.25, &mut scaled);
        close(total, scaled.iter().sum());
        for term in RewardTerm::ALL {
            let (f, s) = (full[term as usize], scaled[term as usize]);
            if term.is_regularization() {
                close(s, 0.25 * f);
            } else {
                close(s, f);
            }
        }
        assert!(full[RewardTerm::ActionRate as usize] < 0.0);
        assert!(full[RewardTerm::CollisionBody as usize] < 0.0);
    }
}
