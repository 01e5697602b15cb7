//! Stairs tunnel up / down (Table II, Fig. 4A): stairs of 0.05 → 0.1 m under a ceiling
//! parallel to the stair slope plane (the plane through the steps' upper corner lines),
//! 0.35 → 0.25 m above it.

use super::stairs::staircase;
use super::{
    at_difficulty, sloped_slab, tunnel_walls, uniform, StairSpec, TerrainCourse, TerrainKind,
    TunnelSpan, ENTRY_CLEARANCE_M, EXIT_MARGIN_M, OBSTACLE_START_M, SLAB_THICKNESS_M,
    STAIR_WIDTH_RANGE_M, TUNNEL_HALF_WIDTH_M, TUNNEL_LENGTH_RANGE_M, TUNNEL_START_RANGE_M,
};
use rand::Rng;

/// Step height at difficulty 0 and 1 (m).
pub const STEP_HEIGHT_RANGE_M: [f32; 2] = [0.05, 0.1];
/// Ceiling height above the stair slope plane at difficulty 0 and 1 (m).
pub const CLEARANCE_RANGE_M: [f32; 2] = [0.35, 0.25];
/// The stairs continue this far past the tunnel exit (m).
const STAIRS_PAST_EXIT_M: f32 = 0.5;

/// The course: the staircase of [`super::stairs`] from [`OBSTACLE_START_M`], a tunnel
/// starting 0.75–1.0 m from the spawn point and 0.8–1.2 m long, in a walled corridor
/// ([`super::tunnel_walls`]).
pub(super) fn build(difficulty: f32, up: bool, rng: &mut impl Rng) -> TerrainCourse {
    let height = at_difficulty(0.0, STEP_HEIGHT_RANGE_M, difficulty);
    let clearance = at_difficulty(ENTRY_CLEARANCE_M, CLEARANCE_RANGE_M, difficulty);
    let width = uniform(rng, STAIR_WIDTH_RANGE_M);
    let start = uniform(rng, TUNNEL_START_RANGE_M);
    let end = start + uniform(rng, TUNNEL_LENGTH_RANGE_M);
    let steps = ((end + STAIRS_PAST_EXIT_M - OBSTACLE_START_M) / width).ceil() as usize;
    let (mut colliders, ground) = staircase(OBSTACLE_START_M, width, height, steps, up);
    let spec = StairSpec {
        start_m: OBSTACLE_START_M,
        width_m: width,
        height_m: height,
        steps,
        up,
    };
    let plane = |x: f32| spec.slope_plane_m(x);
    let (z_start, z_end) = (plane(start) + clearance, plane(end) + clearance);
    colliders.push(sloped_slab(
        start,
        end,
        z_start,
        z_end,
        TUNNEL_HALF_WIDTH_M + SLAB_THICKNESS_M,
        SLAB_THICKNESS_M,
        false,
    ));
    let ceiling_top = z_start.max(z_end) + 2.0 * SLAB_THICKNESS_M;
    colliders.extend(tunnel_walls(end, ceiling_top, &ground));
    TerrainCourse {
        kind: if up {
            TerrainKind::StairsTunnelUp
        } else {
            TerrainKind::StairsTunnelDown
        },
        level: 0,
        colliders,
        ground,
        length_m: end + EXIT_MARGIN_M,
        tunnel: Some(TunnelSpan {
            start_m: start,
            end_m: end,
            clearance_m: clearance,
        }),
        stairs: Some(spec),
        slope_rad: None,
    }
}
