//! The observation, command and action layout (SPEC §3), defined once for workers, learner
//! and deploy.
//!
//! Every vector that crosses a process boundary is laid out here: names, order, offsets and
//! the scales applied before the networks see a value. The joint order everywhere in the
//! project is Unitree's: FR, FL, RR, RL legs, each hip, thigh, calf.

use std::ops::Range;

/// Number of actuated joints of the Go2.
pub const NUM_JOINTS: usize = 12;
/// Number of legs.
pub const NUM_LEGS: usize = 4;
/// Leg names in Unitree order (front-right, front-left, rear-right, rear-left).
pub const LEG_NAMES: [&str; NUM_LEGS] = ["FR", "FL", "RR", "RL"];
/// Joint names in the project's (Unitree's) order.
pub const JOINT_NAMES: [&str; NUM_JOINTS] = [
    "FR_hip", "FR_thigh", "FR_calf", "FL_hip", "FL_thigh", "FL_calf", "RR_hip", "RR_thigh",
    "RR_calf", "RL_hip", "RL_thigh", "RL_calf",
];

/// Policy step: 50 Hz.
pub const POLICY_DT_S: f32 = 0.02;
/// Physics step: 200 Hz.
pub const PHYSICS_DT_S: f32 = 0.005;
/// Physics substeps per policy step (eq. 2 targets are held for these).
pub const SUBSTEPS_PER_POLICY_STEP: usize = 4;
/// Action scale: joint target = default + `ACTION_SCALE` × action (eq. 2, common practice).
pub const ACTION_SCALE: f32 = 0.25;

/// A named slice of a flat vector with the scale applied before the networks see it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    /// Name used in logs and docs.
    pub name: &'static str,
    /// First index.
    pub start: usize,
    /// Number of values.
    pub len: usize,
    /// Multiplier applied to the physical value (unit in `name`) before the network.
    pub scale: f32,
}

impl Segment {
    /// Index range of this segment.
    pub const fn range(&self) -> Range<usize> {
        self.start..self.start + self.len
    }
}

/// Proprioception o_p (42 values) in order: base angular velocity (base frame, rad/s),
/// projected gravity (base frame, unit vector), joint positions minus defaults (rad), joint
/// velocities (rad/s), last action. Scales follow legged_gym (ang vel 0.25, dof vel 0.05).
pub const PROPRIO_SEGMENTS: [Segment; 5] = [
    Segment {
        name: "base_ang_vel_rad_s",
        start: 0,
        len: 3,
        scale: 0.25,
    },
    Segment {
        name: "projected_gravity",
        start: 3,
        len: 3,
        scale: 1.0,
    },
    Segment {
        name: "joint_pos_offset_rad",
        start: 6,
        len: NUM_JOINTS,
        scale: 1.0,
    },
    Segment {
        name: "joint_vel_rad_s",
        start: 18,
        len: NUM_JOINTS,
        scale: 0.05,
    },
    Segment {
        name: "last_action",
        start: 30,
        len: NUM_JOINTS,
        scale: 1.0,
    },
];
/// Length of o_p.
pub const PROPRIO_DIM: usize = 42;

/// Command (v_x m/s, v_y m/s, ω_z rad/s) and its network scales (legged_gym: 2.0, 2.0, 0.25).
pub const COMMAND_SEGMENTS: [Segment; 2] = [
    Segment {
        name: "lin_vel_xy_m_s",
        start: 0,
        len: 2,
        scale: 2.0,
    },
    Segment {
        name: "ang_vel_z_rad_s",
        start: 2,
        len: 1,
        scale: 0.25,
    },
];
/// Length of the command vector.
pub const COMMAND_DIM: usize = 3;

/// Frames of proprioception history the estimator sees (o_{t−4} … o_t, oldest first).
pub const HISTORY_LEN: usize = 5;
/// Length of o_H (210).
pub const HISTORY_DIM: usize = HISTORY_LEN * PROPRIO_DIM;

/// Collision states c (6 binary values): head, base, then the 4 hips in leg order.
pub const COLLISION_NAMES: [&str; 6] = ["head", "base", "FR_hip", "FL_hip", "RR_hip", "RL_hip"];
/// Length of c.
pub const COLLISION_DIM: usize = 6;

/// Estimator output layout (29): v̂ (3), ĉ logits (6), ẑ (20).
pub const ESTIMATE_VELOCITY: Range<usize> = 0..3;
/// ĉ logits inside the estimator output.
pub const ESTIMATE_COLLISION_LOGITS: Range<usize> = 3..9;
/// ẑ inside the estimator output.
pub const ESTIMATE_LATENT: Range<usize> = 9..29;
/// Length of the latent z_l / ẑ.
pub const LATENT_DIM: usize = 20;
/// Length of the estimator output.
pub const ESTIMATE_DIM: usize = 29;

/// Actor input (74): o_p (42), command (3), v̂ (3), sigmoid(ĉ) (6), ẑ (20).
pub const ACTOR_INPUT_DIM: usize = PROPRIO_DIM + COMMAND_DIM + ESTIMATE_DIM;

/// Privileged state the worker measures for the critic and the estimator targets (28 values,
/// SPEC §3 eq. 3, without o_p, the point-cloud encodings and the command), in order. The
/// worker applies each segment's scale before the state leaves it; the names give the
/// physical unit before scaling.
pub const PRIVILEGED_SEGMENTS: [Segment; 6] = [
    Segment {
        name: "base_lin_vel_m_s",
        start: 0,
        len: 3,
        scale: 2.0,
    },
    Segment {
        name: "collision_states",
        start: 3,
        len: COLLISION_DIM,
        scale: 1.0,
    },
    Segment {
        name: "base_height_m",
        start: 9,
        len: 1,
        scale: 1.0,
    },
    Segment {
        name: "foot_contact_forces_n",
        start: 10,
        len: 12,
        scale: 0.01,
    },
    Segment {
        name: "external_force_n",
        start: 22,
        len: 3,
        scale: 0.01,
    },
    Segment {
        name: "external_force_point_m",
        start: 25,
        len: 3,
        scale: 1.0,
    },
];
/// Length of the measured privileged state.
pub const PRIVILEGED_DIM: usize = 28;
/// Base linear velocity inside the privileged state (the target of v̂).
pub const PRIVILEGED_BASE_LIN_VEL: Range<usize> = 0..3;
/// Collision states inside the privileged state (the target of ĉ).
pub const PRIVILEGED_COLLISION: Range<usize> = 3..9;

/// Rays per half of the polar point cloud: 30 polar angles (3°) × 24 azimuths (15°).
///
/// Index order (both halves, eq. 4–6, base frame, rays from the base centre):
/// `index = polar_index × SCAN_AZIMUTH_STEPS + azimuth_index`, every angle a bin centre.
/// - Ground half: α = −88.5° + 3°·polar_index, so index 0 is 1.5° below the horizontal and
///   polar index 29 is 1.5° from straight down (α is the angle from the vertical, negative
///   below the horizontal: SPEC §3).
/// - Space half: α = 1.5° + 3°·polar_index, index 0 is 1.5° from straight up, polar index 29
///   1.5° above the horizontal.
/// - Azimuth β = 15°·azimuth_index counter-clockwise from base +x (0° ahead, 90° left).
///
/// Values are ranges in metres to the first terrain surface, clipped to
/// [`SCAN_MAX_RANGE_M`] (misses read 1 m). The worker's `actor_worker::env::scan` casts them.
pub const SCAN_HALF_DIM: usize = 720;
/// Values per half of the Cartesian point cloud ("w/o PCT"): x, y, z of each of the 720 rays'
/// points in the base frame, point after point in [`SCAN_HALF_DIM`]'s ray order.
pub const CARTESIAN_HALF_DIM: usize = 3 * SCAN_HALF_DIM;
/// Heights of legged_gym's elevation map (the baseline's terrain input): 17 × 11 points under
/// the robot, `index = ix × 11 + iy`. It has no space half.
pub const ELEVATION_MAP_DIM: usize = 187;
/// Depth cameras of the DIS view (the paper's "depth image supervision", §IV-B): front,
/// rear, left and right of the base, in that order.
pub const DEPTH_CAMERAS: usize = 4;
/// Pixels per side of one depth image (square, 90° × 90° field of view).
pub const DEPTH_IMAGE_SIDE: usize = 16;
/// Rows of one camera's image in each half: the ground half holds the rows below the
/// horizon, the space half those above.
pub const DEPTH_HALF_ROWS: usize = DEPTH_IMAGE_SIDE / 2;
/// Values per half of the depth images (512): camera after camera ([`DEPTH_CAMERAS`]'s
/// order), each [`DEPTH_HALF_ROWS`] rows of [`DEPTH_IMAGE_SIDE`] columns, row after row from
/// the top of the half, columns left to right as the camera sees them. Values are depths
/// along the camera's optical axis (m), clipped to [`SCAN_MAX_RANGE_M`] (misses read 1 m).
/// The worker's `actor_worker::env::scan` renders them.
pub const DEPTH_HALF_DIM: usize = DEPTH_CAMERAS * DEPTH_HALF_ROWS * DEPTH_IMAGE_SIDE;
/// Polar angles per half.
pub const SCAN_POLAR_STEPS: usize = 30;
/// Azimuths per half.
pub const SCAN_AZIMUTH_STEPS: usize = 24;
/// Ranges are clipped to this distance; misses read it.
pub const SCAN_MAX_RANGE_M: f32 = 1.0;

/// Ground-encoder output z_g (187) and space-encoder output z_o (90).
pub const GROUND_LATENT_DIM: usize = 187;
/// Space-encoder output length.
pub const SPACE_LATENT_DIM: usize = 90;

/// Critic input (350): o_p (42), privileged state (28), z_g (187), z_o (90), command (3).
pub const CRITIC_INPUT_DIM: usize =
    PROPRIO_DIM + PRIVILEGED_DIM + GROUND_LATENT_DIM + SPACE_LATENT_DIM + COMMAND_DIM;

/// Writes `scale × value` for each segment of `segments` from physical `values` into `out`.
///
/// # Panics
/// If `values` and `out` are shorter than the layout (a programming error, not outside data).
pub fn apply_scales(segments: &[Segment], values: &[f32], out: &mut [f32]) {
    for segment in segments {
        for i in segment.range() {
            out[i] = values[i] * segment.scale;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn contiguous(segments: &[Segment], total: usize) {
        let mut next = 0;
        for segment in segments {
            assert_eq!(segment.start, next, "{} is not contiguous", segment.name);
            next += segment.len;
        }
        assert_eq!(next, total);
    }

    #[test]
    fn layouts_are_contiguous_and_sized_as_the_paper() {
        contiguous(&PROPRIO_SEGMENTS, PROPRIO_DIM);
        contiguous(&COMMAND_SEGMENTS, COMMAND_DIM);
        contiguous(&PRIVILEGED_SEGMENTS, PRIVILEGED_DIM);
        assert_eq!(HISTORY_DIM, 210);
        assert_eq!(ACTOR_INPUT_DIM, 74);
        assert_eq!(CRITIC_INPUT_DIM, 350);
        assert_eq!(SCAN_POLAR_STEPS * SCAN_AZIMUTH_STEPS, SCAN_HALF_DIM);
        assert_eq!(ESTIMATE_LATENT.end, ESTIMATE_DIM);
    }
}
