//! New episodes: a fresh course at the environment's level, the robot turned to its
//! traversal and dropped onto its feet at the default pose (plus noise), Table III drawn, the
//! first observation written with the history filled by it.

use super::batch::ObservationOut;
use super::command::{hold_heading, sample_command};
use super::observe::{write_privileged, write_proprioception, BaseFrameMotion};
use super::randomize::RobotRandomization;
use super::scan::write_view;
use super::slot::{ground_height_m, EnvSlot, EpisodeAccumulator, PinnedCourse, Shared};
use crate::sim::{Go2World, RobotDescription};
use crate::terrain::{LevelScale, TerrainCourse, Traversal};
use common::config::SimConfig;
use common::layout::{NUM_JOINTS, PROPRIO_DIM};
use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// At reset the robot is placed this high above the point where its lowest foot would touch
/// the ground (m), then drops onto its feet.
pub const RESET_DROP_HEIGHT_M: f32 = 0.02;

/// Base height above the ground at which the lowest foot sphere of a level robot with joint
/// positions `joint_pos_rad` touches the ground (forward kinematics of the description).
pub fn standing_base_height_m(robot: &RobotDescription, joint_pos_rad: &[f32; NUM_JOINTS]) -> f32 {
    let mut lowest_m = f32::INFINITY;
    for (leg_index, leg) in robot.legs.iter().enumerate() {
        let mut pose = Isometry3::identity();
        for (joint_index, joint) in leg.joints().into_iter().enumerate() {
            let [roll, pitch, yaw] = joint.origin_rpy_rad;
            let origin = Isometry3::from_parts(
                Translation3::from(Vector3::from(joint.origin_m)),
                UnitQuaternion::from_euler_angles(roll, pitch, yaw),
            );
            let axis = Unit::new_normalize(Vector3::from(joint.axis));
            let angle = joint_pos_rad[leg_index * 3 + joint_index];
            pose = pose * origin * UnitQuaternion::from_axis_angle(&axis, angle);
        }
        if let Some((centre_m, radius_m)) = leg.foot_sphere() {
            let foot = pose.transform_point(&nalgebra::Point3::from(centre_m));
            lowest_m = lowest_m.min(foot.z - radius_m);
        }
    }
    if lowest_m.is_finite() {
        -lowest_m
    } else {
        robot.home_pose.base_height_m
    }
}

/// How far from its traversal's heading a robot spawns on a crawl course: uniform in
/// ±`course_spawn_yaw_offset_rad`, none on pinned (evaluation) courses. The heading control
/// then asks for a turn, so ω_z tracking is earned, not paid for standing.
pub(super) fn spawn_yaw_offset_rad(
    pinned: Option<PinnedCourse>,
    sim: &SimConfig,
    rng: &mut ChaCha8Rng,
) -> f32 {
    let limit = sim.course_spawn_yaw_offset_rad;
    if pinned.is_some() || limit <= 0.0 {
        return 0.0;
    }
    rng.random_range(-limit..=limit)
}

/// New episode: on crawl courses a fresh course at the env's level, the robot turned to one
/// of the four traversals and a course-directed command; on flat ground a random yaw and a
/// free command. Joints at the default pose plus uniform noise (within range), dropped from
/// just above the ground; Table III drawn and applied with domain randomization; reward
/// memory cleared.
pub(super) fn reset_slot(slot: &mut EnvSlot, shared: &Shared) {
    slot.traversal = match (slot.pinned, slot.fixed_traversal) {
        (Some(pinned), _) => Some(pinned.traversal),
        (None, Some(fixed)) => Some(fixed),
        (None, None) => shared.crawl.then(|| Traversal::sample(&mut slot.rng)),
    };
    if shared.crawl && slot.pinned.is_none() {
        let course = TerrainCourse::generate(
            slot.kind,
            slot.level,
            LevelScale::from_config(&shared.sim),
            &mut slot.rng,
        );
        // The generators' colliders are valid by construction (tested); should a world still
        // fail to build, the env keeps its last course.
        if let Ok(world) = Go2World::new(&shared.robot, &shared.sim, &course.colliders) {
            slot.world = world;
            slot.course = course;
        }
    }
    let rng = &mut slot.rng;
    let noise = shared.reset_joint_noise_rad;
    let mut joint_pos_rad = shared.default_joint_pos_rad;
    for (q, range) in joint_pos_rad.iter_mut().zip(&shared.joint_ranges_rad) {
        if noise > 0.0 {
            *q += rng.random_range(-noise..noise);
        }
        *q = q.clamp(range[0], range[1]);
    }
    let yaw_rad = match slot.traversal {
        Some(traversal) => {
            traversal.yaw_rad() + spawn_yaw_offset_rad(slot.pinned, &shared.sim, rng)
        }
        None => rng.random_range(-std::f32::consts::PI..std::f32::consts::PI),
    };
    if shared.domain_randomization {
        slot.randomization = RobotRandomization::sample(rng);
        slot.randomization
            .apply(&mut slot.world, &shared.robot, &shared.sim);
        slot.push.reset(rng);
    }
    let height_m = slot.course.ground.height_m(0.0, 0.0)
        + standing_base_height_m(&shared.robot, &joint_pos_rad)
        + RESET_DROP_HEIGHT_M;
    slot.world
        .reset([0.0, 0.0, height_m], yaw_rad, &joint_pos_rad);
    sample_command(slot, shared);
    slot.tracker.reset(&slot.world.state().joint_vel_rad_s);
    slot.episode = EpisodeAccumulator::default();
    slot.episode_limit_steps = shared.max_episode_steps;
}

/// Writes the privileged view of `slot`'s current state, if scans are on.
pub(super) fn write_scans(
    slot: &EnvSlot,
    shared: &Shared,
    ground_out: &mut [f32],
    space_out: &mut [f32],
) {
    if let Some(view) = shared.view {
        write_view(
            view,
            &shared.pattern,
            &slot.world,
            &slot.course.ground,
            ground_out,
            space_out,
        );
    }
}

/// Writes the observation of a freshly reset env (history filled with its first frame) and
/// returns that first o_p.
pub(super) fn write_first_observation(
    slot: &mut EnvSlot,
    shared: &Shared,
    out: ObservationOut<'_>,
) -> [f32; PROPRIO_DIM] {
    let state = slot.world.state();
    let motion = BaseFrameMotion::from_state(state);
    let last_action = slot.tracker.last_action();
    write_proprioception(
        state,
        &motion,
        &shared.default_joint_pos_rad,
        last_action,
        out.proprio,
    );
    slot.previous_proprio = *out.proprio;
    slot.history.fill(out.proprio);
    out.history.copy_from_slice(slot.history.as_slice());
    let yaw_rad = state.yaw_rad();
    hold_heading(slot, shared, yaw_rad);
    slot.command.write_observation(out.command);
    let state = slot.world.state();
    let base_height_m = state.base_position_m[2] - ground_height_m(&slot.course, state);
    write_privileged(state, &motion, base_height_m, out.privileged);
    write_scans(slot, shared, out.ground_scan, out.space_scan);
    *out.proprio
}
