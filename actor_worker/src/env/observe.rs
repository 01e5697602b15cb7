//! Observations (SPEC §3): proprioception o_p from the simulator's state (built by
//! [`common::proprioception`], the code the deployed controller runs too) and the measured
//! privileged state, laid out and scaled exactly as [`common::layout`] defines them.

use crate::sim::RobotState;
use common::layout::{NUM_JOINTS, PRIVILEGED_DIM, PRIVILEGED_SEGMENTS, PROPRIO_DIM};
use common::proprioception::ProprioceptiveState;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// The robot's motion expressed in its base frame: what o_p, the privileged state and the
/// rewards are computed from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseFrameMotion {
    /// Base linear velocity in the base frame (m/s).
    pub lin_vel_m_s: [f32; 3],
    /// Base angular velocity in the base frame (rad/s).
    pub ang_vel_rad_s: [f32; 3],
    /// Unit gravity direction in the base frame: (0, 0, −1) when level.
    pub projected_gravity: [f32; 3],
    /// Roll about the base x axis (rad), ZYX Euler angles.
    pub roll_rad: f32,
    /// Pitch about the base y axis (rad), ZYX Euler angles.
    pub pitch_rad: f32,
}

impl BaseFrameMotion {
    /// Rotates the world-frame velocities and gravity of `state` into its base frame.
    pub fn from_state(state: &RobotState) -> Self {
        let [x, y, z, w] = state.base_orientation_xyzw;
        let world_from_base = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        let (roll_rad, pitch_rad, _yaw) = world_from_base.euler_angles();
        let to_base = |v: [f32; 3]| {
            let base = world_from_base.inverse_transform_vector(&Vector3::from(v));
            [base.x, base.y, base.z]
        };
        Self {
            lin_vel_m_s: to_base(state.base_lin_vel_world_m_s),
            ang_vel_rad_s: to_base(state.base_ang_vel_world_rad_s),
            projected_gravity: to_base([0.0, 0.0, -1.0]),
            roll_rad,
            pitch_rad,
        }
    }
}

/// What o_p is made of, from the simulator's state and its base-frame motion.
fn proprioceptive_state(state: &RobotState, motion: &BaseFrameMotion) -> ProprioceptiveState {
    ProprioceptiveState {
        base_ang_vel_rad_s: motion.ang_vel_rad_s,
        projected_gravity: motion.projected_gravity,
        joint_pos_rad: state.joint_pos_rad,
        joint_vel_rad_s: state.joint_vel_rad_s,
    }
}

/// Writes o_p (42, [`common::proprioception::write_proprioception`]) of the simulated robot;
/// `last_action` is the action the policy took before this observation (zeros after a reset).
pub fn write_proprioception(
    state: &RobotState,
    motion: &BaseFrameMotion,
    default_joint_pos_rad: &[f32; NUM_JOINTS],
    last_action: &[f32; NUM_JOINTS],
    out: &mut [f32; PROPRIO_DIM],
) {
    common::proprioception::write_proprioception(
        &proprioceptive_state(state, motion),
        default_joint_pos_rad,
        last_action,
        out,
    );
}

/// Writes the measured privileged state (28, scaled per [`PRIVILEGED_SEGMENTS`]): base linear
/// velocity in the base frame, collision states c (head, base, 4 hips; 0/1), base height
/// above the terrain under the base, foot contact forces (world frame, legs in Unitree order,
/// x y z each), external push force (world frame) and its point (base frame).
pub fn write_privileged(
    state: &RobotState,
    motion: &BaseFrameMotion,
    base_height_m: f32,
    out: &mut [f32; PRIVILEGED_DIM],
) {
    let mut physical = [0.0; PRIVILEGED_DIM];
    physical[PRIVILEGED_SEGMENTS[0].range()].copy_from_slice(&motion.lin_vel_m_s);
    for (value, &collision) in physical[PRIVILEGED_SEGMENTS[1].range()]
        .iter_mut()
        .zip(&state.body_collisions)
    {
        *value = f32::from(u8::from(collision));
    }
    physical[PRIVILEGED_SEGMENTS[2].start] = base_height_m;
    for (chunk, force) in physical[PRIVILEGED_SEGMENTS[3].range()]
        .chunks_exact_mut(3)
        .zip(&state.foot_contact_force_world_n)
    {
        chunk.copy_from_slice(force);
    }
    physical[PRIVILEGED_SEGMENTS[4].range()].copy_from_slice(&state.external_force_world_n);
    physical[PRIVILEGED_SEGMENTS[5].range()].copy_from_slice(&state.external_force_point_base_m);
    common::layout::apply_scales(&PRIVILEGED_SEGMENTS, &physical, out);
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::layout::PRIVILEGED_COLLISION;

    fn close(a: f32, b: f32) {
        assert!((a - b).abs() < 1e-5, "{a} != {b}");
    }

    fn yawed_state() -> RobotState {
        // Rotation of +90° about z: base x points along world y.
        let half = std::f32::consts::FRAC_PI_4;
        RobotState {
            base_orientation_xyzw: [0.0, 0.0, half.sin(), half.cos()],
            base_lin_vel_world_m_s: [0.0, 1.0, 0.5],
            base_ang_vel_world_rad_s: [0.2, 0.0, 1.0],
            ..RobotState::default()
        }
    }

    #[test]
    fn velocities_and_gravity_are_rotated_into_the_base_frame() {
        let motion = BaseFrameMotion::from_state(&yawed_state());
        // World +y is base +x; world +x is base −y.
        close(motion.lin_vel_m_s[0], 1.0);
        close(motion.lin_vel_m_s[1], 0.0);
        close(motion.lin_vel_m_s[2], 0.5);
        close(motion.ang_vel_rad_s[0], 0.0);
        close(motion.ang_vel_rad_s[1], -0.2);
        close(motion.ang_vel_rad_s[2], 1.0);
        assert_eq!(
            motion.projected_gravity.map(|g| (g * 1e5).round() / 1e5),
            [0.0, 0.0, -1.0]
        );
        close(motion.roll_rad, 0.0);
        close(motion.pitch_rad, 0.0);
    }

    #[test]
    fn pitched_base_sees_gravity_forward_and_reports_pitch() {
        // Pitch nose-down by 0.3 rad (rotation about +y).
        let angle: f32 = 0.3;
        let state = RobotState {
            base_orientation_xyzw: [0.0, (angle / 2.0).sin(), 0.0, (angle / 2.0).cos()],
            ..RobotState::default()
        };
        let motion = BaseFrameMotion::from_state(&state);
        close(motion.projected_gravity[0], angle.sin());
        close(motion.projected_gravity[2], -angle.cos());
        close(motion.pitch_rad, angle);
    }

    #[test]
    fn proprioception_follows_the_layout_and_scales() {
        let mut state = yawed_state();
        let default_pose = [
            0.1, 0.8, -1.5, -0.1, 0.8, -1.5, 0.1, 1.0, -1.5, -0.1, 1.0, -1.5,
        ];
        state.joint_pos_rad = default_pose;
        state.joint_pos_rad[4] += 0.2;
        state.joint_vel_rad_s[11] = 4.0;
        let mut last_action = [0.0; NUM_JOINTS];
        last_action[0] = -0.7;
        let motion = BaseFrameMotion::from_state(&state);
        let mut out = [0.0; PROPRIO_DIM];
        write_proprioception(&state, &motion, &default_pose, &last_action, &mut out);
        close(out[1], -0.2 * 0.25); // ω_y scaled 0.25
        close(out[2], 0.25); // ω_z = 1 rad/s scaled
        close(out[5], -1.0); // gravity z
        for (joint, value) in out[6..18].iter().enumerate() {
            close(*value, if joint == 4 { 0.2 } else { 0.0 });
        }
        close(out[18 + 11], 4.0 * 0.05);
        close(out[30], -0.7);
    }

    #[test]
    fn privileged_state_follows_the_layout_and_scales() {
        let mut state = yawed_state();
        state.body_collisions = [false, true, false, false, true, false];
        state.foot_contact_force_world_n[1] = [1.0, 2.0, 100.0];
        state.external_force_world_n = [30.0, 0.0, 0.0];
        state.external_force_point_base_m = [0.1, 0.0, 0.05];
        let motion = BaseFrameMotion::from_state(&state);
        let mut out = [0.0; PRIVILEGED_DIM];
        write_privileged(&state, &motion, 0.31, &mut out);
        close(out[0], 2.0); // base-frame v_x 1 m/s, scaled 2
        close(out[2], 1.0);
        assert_eq!(&out[PRIVILEGED_COLLISION], &[0.0, 1.0, 0.0, 0.0, 1.0, 0.0]);
        close(out[9], 0.31);
        close(out[10 + 3], 0.01);
        close(out[10 + 5], 1.0);
        close(out[22], 0.3);
        close(out[25], 0.1);
        close(out[27], 0.05);
    }
}
