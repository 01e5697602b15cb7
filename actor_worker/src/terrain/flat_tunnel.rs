//! Flat tunnel (Table II, Fig. 4B): a ceiling 0.40 → 0.22 m above flat ground, in a walled
//! corridor from behind the spawn point to past the exit (the way along is through it).

use super::{
    at_difficulty, box_between, tunnel_walls, uniform, GroundProfile, TerrainCourse, TerrainKind,
    TunnelSpan, ENTRY_CLEARANCE_M, EXIT_MARGIN_M, SLAB_THICKNESS_M, TUNNEL_HALF_WIDTH_M,
    TUNNEL_LENGTH_RANGE_M, TUNNEL_START_RANGE_M,
};
use crate::sim::TerrainCollider;
use rand::Rng;

/// Ceiling height above the ground at difficulty 0 and 1 (m).
pub const CLEARANCE_RANGE_M: [f32; 2] = [0.40, 0.22];

/// The course: flat ground and a tunnel starting 0.75–1.0 m from the spawn point, 0.8–1.2 m
/// long.
pub(super) fn build(difficulty: f32, rng: &mut impl Rng) -> TerrainCourse {
    let clearance = at_difficulty(ENTRY_CLEARANCE_M, CLEARANCE_RANGE_M, difficulty);
    let start = uniform(rng, TUNNEL_START_RANGE_M);
    let end = start + uniform(rng, TUNNEL_LENGTH_RANGE_M);
    let half_width = TUNNEL_HALF_WIDTH_M + SLAB_THICKNESS_M;
    let mut colliders = vec![
        TerrainCollider::flat_ground(),
        box_between(
            [start, -half_width, clearance],
            [end, half_width, clearance + SLAB_THICKNESS_M],
        ),
    ];
    let ground = GroundProfile::flat();
    colliders.extend(tunnel_walls(end, clearance + SLAB_THICKNESS_M, &ground));
    TerrainCourse {
        kind: TerrainKind::FlatTunnel,
        level: 0,
        colliders,
        ground,
        length_m: end + EXIT_MARGIN_M,
        tunnel: Some(TunnelSpan {
            start_m: start,
            end_m: end,
            clearance_m: clearance,
        }),
        stairs: None,
        slope_rad: None,
    }
}
