//! Terminations: why an episode must end now (tilt, trunk on the ground, base too low, a
//! non-finite state, the time limit), terminations before time-outs.

use super::episode::EpisodeEnd;
use super::observe::BaseFrameMotion;
use super::slot::Shared;
use crate::sim::RobotState;

pub(super) fn all_finite(state: &RobotState) -> bool {
    let finite = |values: &[f32]| values.iter().all(|v| v.is_finite());
    finite(&state.base_position_m)
        && finite(&state.base_orientation_xyzw)
        && finite(&state.base_lin_vel_world_m_s)
        && finite(&state.base_ang_vel_world_rad_s)
        && finite(&state.joint_pos_rad)
        && finite(&state.joint_vel_rad_s)
}

/// Why the episode must end now, if it must (terminations before time-outs).
pub(super) fn episode_end(
    state: &RobotState,
    motion: &BaseFrameMotion,
    base_height_m: f32,
    steps: u32,
    limit_steps: u32,
    shared: &Shared,
) -> Option<EpisodeEnd> {
    if motion.roll_rad.abs() > shared.terminate_tilt_rad
        || motion.pitch_rad.abs() > shared.terminate_tilt_rad
    {
        return Some(EpisodeEnd::Tilt);
    }
    // Head (0) and base (1) lying on the ground: a contact force pointing more up than
    // sideways. A ceiling pushes down and a tunnel's entrance face sideways; their friction
    // can tilt the sum a little upward, which must not end the episode (the robot is meant
    // to bump into the tunnel and duck, eq. 9–10).
    let trunk_on_ground = (0..2).any(|part| {
        let [x, y, z] = state.body_contact_force_world_n[part];
        state.body_collisions[part] && z > x.hypot(y)
    });
    if shared.terminate_on_trunk_contact && trunk_on_ground {
        return Some(EpisodeEnd::TrunkContact);
    }
    if base_height_m < shared.terminate_base_height_m {
        return Some(EpisodeEnd::BaseTooLow);
    }
    if steps >= limit_steps {
        return Some(EpisodeEnd::TimeOut);
    }
    None
}
