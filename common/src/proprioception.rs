//! Proprioception o_p (SPEC §3), its five-frame history o_H, and the action → joint-target
//! map (eq. 2): one implementation, called by the simulator's environments and by the
//! deployed controller, so that on the robot the policy reads exactly what it read in
//! training and its actions mean the same targets.

use crate::layout::{
    apply_scales, ACTION_SCALE, HISTORY_DIM, HISTORY_LEN, NUM_JOINTS, PROPRIO_DIM, PROPRIO_SEGMENTS,
};

/// Raw actions are clipped to ±this before scaling (legged_gym's `clip_actions`): in
/// training, and on the robot unless its deploy config sets another clip.
pub const ACTION_CLIP: f32 = 100.0;

/// What o_p is made of, every vector in the base frame: what the simulator computes from its
/// world-frame state and the Go2 reports from its IMU and motor encoders.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProprioceptiveState {
    /// Base angular velocity in the base frame (rad/s): the IMU's gyroscope.
    pub base_ang_vel_rad_s: [f32; 3],
    /// Unit gravity direction in the base frame, (0, 0, −1) when level
    /// ([`projected_gravity`]).
    pub projected_gravity: [f32; 3],
    /// Joint positions (rad), Unitree joint order.
    pub joint_pos_rad: [f32; NUM_JOINTS],
    /// Joint velocities (rad/s).
    pub joint_vel_rad_s: [f32; NUM_JOINTS],
}

/// `v` (world frame) in the base frame, R(q)ᵀ·v, for the base orientation `orientation_wxyz`
/// (world from base, a unit quaternion (w, x, y, z) as the Go2's IMU reports it; the
/// simulator's (x, y, z, w) reordered).
pub fn world_to_base(orientation_wxyz: [f32; 4], v: [f32; 3]) -> [f32; 3] {
    let [w, x, y, z] = orientation_wxyz;
    let rotation = [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ];
    std::array::from_fn(|i| rotation[0][i] * v[0] + rotation[1][i] * v[1] + rotation[2][i] * v[2])
}

/// Unit gravity direction in the base frame, R(q)ᵀ·(0, 0, −1), for the base orientation
/// `orientation_wxyz` ([`world_to_base`]). The quaternion is normalised first: an IMU's
/// need not be exactly unit.
pub fn projected_gravity(orientation_wxyz: [f32; 4]) -> [f32; 3] {
    let norm = orientation_wxyz.iter().map(|c| c * c).sum::<f32>().sqrt();
    world_to_base(orientation_wxyz.map(|c| c / norm), [0.0, 0.0, -1.0])
}

/// Writes o_p (42, scaled per [`PROPRIO_SEGMENTS`]): base angular velocity, projected
/// gravity, joint positions minus the default pose, joint velocities, and `last_action` (the
/// clipped action the policy took before this observation; zeros after a reset).
pub fn write_proprioception(
    state: &ProprioceptiveState,
    default_joint_pos_rad: &[f32; NUM_JOINTS],
    last_action: &[f32; NUM_JOINTS],
    out: &mut [f32; PROPRIO_DIM],
) {
    let mut physical = [0.0; PROPRIO_DIM];
    physical[PROPRIO_SEGMENTS[0].range()].copy_from_slice(&state.base_ang_vel_rad_s);
    physical[PROPRIO_SEGMENTS[1].range()].copy_from_slice(&state.projected_gravity);
    for (offset, (q, q_default)) in physical[PROPRIO_SEGMENTS[2].range()]
        .iter_mut()
        .zip(state.joint_pos_rad.iter().zip(default_joint_pos_rad))
    {
        *offset = q - q_default;
    }
    physical[PROPRIO_SEGMENTS[3].range()].copy_from_slice(&state.joint_vel_rad_s);
    physical[PROPRIO_SEGMENTS[4].range()].copy_from_slice(last_action);
    apply_scales(&PROPRIO_SEGMENTS, &physical, out);
}

/// The last [`HISTORY_LEN`] frames of (scaled) o_p, oldest first: o_H of the estimator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProprioHistory {
    frames: [f32; HISTORY_DIM],
}

impl Default for ProprioHistory {
    fn default() -> Self {
        Self {
            frames: [0.0; HISTORY_DIM],
        }
    }
}

impl ProprioHistory {
    /// Starts a new episode (or, on the robot, the policy's engagement): every frame is
    /// `first`, no made-up zeros before the start.
    pub fn fill(&mut self, first: &[f32; PROPRIO_DIM]) {
        for frame in self.frames.chunks_exact_mut(PROPRIO_DIM) {
            frame.copy_from_slice(first);
        }
    }

    /// Drops the oldest frame and appends `newest`.
    pub fn push(&mut self, newest: &[f32; PROPRIO_DIM]) {
        self.frames.copy_within(PROPRIO_DIM.., 0);
        self.frames[(HISTORY_LEN - 1) * PROPRIO_DIM..].copy_from_slice(newest);
    }

    /// o_H (210): o_{t−4} … o_t.
    pub fn as_slice(&self) -> &[f32; HISTORY_DIM] {
        &self.frames
    }
}

/// Eq. 2: the action clipped to ±`clip` (the policy's last action from then on) and the joint
/// targets q* = q₀ + [`ACTION_SCALE`]·a it gives, as `(clipped, targets_rad)`. `action` holds
/// one value per joint (panics if shorter).
pub fn joint_targets(
    default_joint_pos_rad: &[f32; NUM_JOINTS],
    action: &[f32],
    clip: f32,
) -> ([f32; NUM_JOINTS], [f32; NUM_JOINTS]) {
    let clipped: [f32; NUM_JOINTS] = std::array::from_fn(|j| action[j].clamp(-clip, clip));
    let targets_rad = std::array::from_fn(|j| default_joint_pos_rad[j] + ACTION_SCALE * clipped[j]);
    (clipped, targets_rad)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_yawed_base_sees_world_y_as_its_x() {
        // +90° about z: base x points along world +y.
        let half = std::f32::consts::FRAC_PI_4;
        let v = world_to_base([half.cos(), 0.0, 0.0, half.sin()], [0.0, 1.0, 0.5]);
        for (got, want) in v.iter().zip([1.0, 0.0, 0.5]) {
            assert!((got - want).abs() < 1e-6, "{v:?}");
        }
    }

    #[test]
    fn gravity_of_a_level_pitched_and_rolled_base() {
        assert_eq!(projected_gravity([1.0, 0.0, 0.0, 0.0]), [0.0, 0.0, -1.0]);
        // Not normalised: the same direction.
        assert_eq!(projected_gravity([2.0, 0.0, 0.0, 0.0]), [0.0, 0.0, -1.0]);
        let half = 0.25f32 * std::f32::consts::PI;
        // Nose down by 90° (pitch +π/2 about y): gravity points forward in the base frame.
        let pitched = projected_gravity([half.cos(), 0.0, half.sin(), 0.0]);
        assert!(
            (pitched[0] - 1.0).abs() < 1e-6 && pitched[2].abs() < 1e-6,
            "{pitched:?}"
        );
        // Rolled right side down by 90° (roll +π/2 about x): gravity along −y.
        let rolled = projected_gravity([half.cos(), half.sin(), 0.0, 0.0]);
        assert!(
            (rolled[1] + 1.0).abs() < 1e-6 && rolled[2].abs() < 1e-6,
            "{rolled:?}"
        );
    }

    #[test]
    fn proprioception_follows_the_layout_and_its_scales() {
        let mut state = ProprioceptiveState {
            base_ang_vel_rad_s: [0.4, -0.8, 1.2],
            projected_gravity: [0.0, 0.0, -1.0],
            joint_pos_rad: [0.1; NUM_JOINTS],
            joint_vel_rad_s: [0.0; NUM_JOINTS],
        };
        state.joint_pos_rad[0] = 0.3;
        state.joint_vel_rad_s[11] = 2.0;
        let mut last_action = [0.0; NUM_JOINTS];
        last_action[5] = -1.5;
        let mut out = [0.0; PROPRIO_DIM];
        write_proprioception(&state, &[0.1; NUM_JOINTS], &last_action, &mut out);
        let mut expected = [0.0f32; PROPRIO_DIM];
        expected[..3].copy_from_slice(&[0.1, -0.2, 0.3]); // × 0.25
        expected[5] = -1.0;
        expected[6] = 0.2;
        expected[18 + 11] = 0.1; // × 0.05
        expected[30 + 5] = -1.5;
        for (i, (a, b)) in out.iter().zip(&expected).enumerate() {
            assert!((a - b).abs() < 1e-6, "o_p[{i}] = {a}, expected {b}");
        }
    }

    #[test]
    fn history_starts_filled_and_keeps_the_oldest_first() {
        let mut history = ProprioHistory::default();
        history.fill(&[1.0; PROPRIO_DIM]);
        assert!(history.as_slice().iter().all(|&v| v == 1.0));
        history.push(&[2.0; PROPRIO_DIM]);
        history.push(&[3.0; PROPRIO_DIM]);
        let frames: Vec<f32> = history
            .as_slice()
            .chunks_exact(PROPRIO_DIM)
            .map(|frame| frame[0])
            .collect();
        assert_eq!(frames, [1.0, 1.0, 1.0, 2.0, 3.0]);
    }

    #[test]
    fn targets_are_the_default_pose_plus_a_quarter_of_the_clipped_action() {
        let default = [0.5; NUM_JOINTS];
        let mut action = [0.0; NUM_JOINTS];
        action[0] = 2.0;
        action[1] = -300.0;
        action[2] = f32::INFINITY;
        let (clipped, targets) = joint_targets(&default, &action, ACTION_CLIP);
        assert_eq!(clipped[0], 2.0);
        assert_eq!(targets[0], 1.0);
        assert_eq!(clipped[1], -ACTION_CLIP);
        assert_eq!(targets[1], 0.5 - 25.0);
        assert_eq!(clipped[2], ACTION_CLIP);
        assert_eq!(targets[3], 0.5);
        let (tight, _) = joint_targets(&default, &action, 1.0);
        assert_eq!(tight[0], 1.0);
    }
}
