//! Slope up / slope down (Table II): a ramp of 0.05 → 0.4 rad between two plateaus.

use super::{
    at_difficulty, box_between, sloped_slab, GroundProfile, TerrainCourse, TerrainKind,
    COURSE_HALF_LENGTH_M, COURSE_HALF_WIDTH_M, EXIT_MARGIN_M, OBSTACLE_START_M,
};
use crate::sim::TerrainCollider;

/// Ramp angle at difficulty 0 and 1 (rad).
pub const SLOPE_RANGE_RAD: [f32; 2] = [0.05, 0.4];
/// Horizontal run of the ramp (m): at 0.4 rad it climbs 0.85 m.
pub const RAMP_RUN_M: f32 = 2.0;
/// Thickness of the ramp slab (m).
const RAMP_THICKNESS_M: f32 = 1.0;

/// The course: flat ground, the ramp from [`OBSTACLE_START_M`] over [`RAMP_RUN_M`], then a
/// plateau. `up` climbs along +x; otherwise the robot starts on the high plateau.
pub(super) fn build(difficulty: f32, up: bool) -> TerrainCourse {
    let angle = at_difficulty(0.0, SLOPE_RANGE_RAD, difficulty);
    let x_start = OBSTACLE_START_M;
    let x_end = x_start + RAMP_RUN_M;
    let height = RAMP_RUN_M * angle.tan();
    let (z_start, z_end) = if up { (0.0, height) } else { (height, 0.0) };
    let mut colliders = vec![TerrainCollider::flat_ground()];
    // A ramp of 0 rad (the entry level) is the flat ground itself.
    if height > 0.0 {
        colliders.push(sloped_slab(
            x_start,
            x_end,
            z_start,
            z_end,
            COURSE_HALF_WIDTH_M,
            RAMP_THICKNESS_M,
            true,
        ));
        colliders.push(if up {
            box_between(
                [x_end, -COURSE_HALF_WIDTH_M, 0.0],
                [COURSE_HALF_LENGTH_M, COURSE_HALF_WIDTH_M, height],
            )
        } else {
            box_between(
                [-COURSE_HALF_LENGTH_M, -COURSE_HALF_WIDTH_M, 0.0],
                [x_start, COURSE_HALF_WIDTH_M, height],
            )
        });
    }
    TerrainCourse {
        kind: if up {
            TerrainKind::SlopeUp
        } else {
            TerrainKind::SlopeDown
        },
        level: 0,
        colliders,
        ground: GroundProfile::from_knots(vec![[x_start, z_start], [x_end, z_end]]),
        length_m: x_end + EXIT_MARGIN_M,
        tunnel: None,
        stairs: None,
        slope_rad: Some(angle),
    }
}
