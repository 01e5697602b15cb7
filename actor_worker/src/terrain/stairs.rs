//! Stairs up / stairs down (Table II): steps of 0.05 → 0.15 m, stair width 0.25–0.3 m.

use super::{
    at_difficulty, box_between, uniform, GroundProfile, StairSpec, TerrainCourse, TerrainKind,
    COURSE_HALF_LENGTH_M, COURSE_HALF_WIDTH_M, EXIT_MARGIN_M, OBSTACLE_START_M,
    STAIR_WIDTH_RANGE_M,
};
use crate::sim::TerrainCollider;
use rand::Rng;

/// Step height at difficulty 0 and 1 (m).
pub const STEP_HEIGHT_RANGE_M: [f32; 2] = [0.05, 0.15];
/// The staircase covers at least this run (m).
pub const STAIRS_RUN_M: f32 = 2.0;

/// A staircase from `x_start`: `steps` steps of `width` × `height`. Going up along +x, the
/// last step's top is a plateau; going down, the robot starts on a platform `steps × height`
/// high and the last step is the ground. Returns the colliders (ground first) and the
/// profile.
pub(super) fn staircase(
    x_start: f32,
    width: f32,
    height: f32,
    steps: usize,
    up: bool,
) -> (Vec<TerrainCollider>, GroundProfile) {
    let half_width = COURSE_HALF_WIDTH_M;
    let mut colliders = vec![TerrainCollider::flat_ground()];
    let top_of = |step: usize| {
        if up {
            (step + 1) as f32 * height
        } else {
            (steps - 1 - step) as f32 * height
        }
    };
    let mut knots = vec![[x_start, if up { 0.0 } else { steps as f32 * height }]];
    if !up && height > 0.0 {
        colliders.push(box_between(
            [-COURSE_HALF_LENGTH_M, -half_width, 0.0],
            [x_start, half_width, steps as f32 * height],
        ));
    }
    for step in 0..steps {
        let x0 = x_start + step as f32 * width;
        let last = step + 1 == steps;
        let x1 = if up && last {
            COURSE_HALF_LENGTH_M
        } else {
            x0 + width
        };
        let top = top_of(step);
        if top > 0.0 {
            colliders.push(box_between([x0, -half_width, 0.0], [x1, half_width, top]));
        }
        knots.push([x0, top]);
        knots.push([x0 + width, top]);
    }
    (colliders, GroundProfile::from_knots(knots))
}

/// The course: flat ground, then the staircase from [`OBSTACLE_START_M`] over at least
/// [`STAIRS_RUN_M`].
pub(super) fn build(difficulty: f32, up: bool, rng: &mut impl Rng) -> TerrainCourse {
    let height = at_difficulty(0.0, STEP_HEIGHT_RANGE_M, difficulty);
    let width = uniform(rng, STAIR_WIDTH_RANGE_M);
    let steps = (STAIRS_RUN_M / width).ceil() as usize;
    let (colliders, ground) = staircase(OBSTACLE_START_M, width, height, steps, up);
    TerrainCourse {
        kind: if up {
            TerrainKind::StairsUp
        } else {
            TerrainKind::StairsDown
        },
        level: 0,
        colliders,
        ground,
        length_m: OBSTACLE_START_M + steps as f32 * width + EXIT_MARGIN_M,
        tunnel: None,
        stairs: Some(StairSpec {
            start_m: OBSTACLE_START_M,
            width_m: width,
            height_m: height,
            steps,
            up,
        }),
        slope_rad: None,
    }
}
