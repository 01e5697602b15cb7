//! Crawl-space terrain courses (Table II, SPEC §2): one generator per terrain kind, each
//! parameterised by a curriculum level from easy (0) to hard (L − 1).
//!
//! Every environment owns its world, so a course is built at the origin of its own world:
//! the robot spawns at x = y = 0 and the course runs along +x (the *course direction*).
//! Obstacles are boxes (steps, walls, ceilings) and tilted boxes (ramps, the sloped ceilings
//! of stairs tunnels) on the ground half-space: box ray casts are the cheapest ones rapier
//! has (issue 6 §7), and every course has an exact [`GroundProfile`] for base heights and the
//! baseline's elevation map.
//!
//! | kind | curriculum parameter (Table II's easiest → hardest) | share |
//! |---|---|---|
//! | slope up / down | ramp angle 0.05 → 0.4 rad | 0.05 / 0.05 |
//! | stairs up / down | step height 0.05 → 0.15 m | 0.20 / 0.15 |
//! | stairs tunnel up / down | step 0.05 → 0.1 m, clearance above the stair slope plane 0.35 → 0.25 m | 0.20 / 0.15 |
//! | flat tunnel | clearance 0.40 → 0.22 m | 0.20 |
//!
//! Optional entry levels ([`LevelScale`]) lie below Table II's easiest: at the first there is
//! no obstacle (ramps of 0 rad, steps of 0 m, ceilings [`ENTRY_CLEARANCE_M`] high), and each
//! next one closes evenly on Table II's easiest.
//!
//! Randomized per course (Table III): stair width 0.25–0.3 m, tunnel start 0.75–1.0 m from the
//! spawn point, tunnel length 0.8–1.2 m. Tunnels stand in a corridor 1.2 m wide (a Go2 fits
//! sideways) whose walls run from behind the spawn point to past the exit, so a robot told to
//! go along the course must go through the tunnel, not around it.

mod flat_tunnel;
mod slope;
mod stairs;
mod stairs_tunnel;

pub use flat_tunnel::CLEARANCE_RANGE_M as FLAT_TUNNEL_CLEARANCE_RANGE_M;
pub use stairs_tunnel::CLEARANCE_RANGE_M as STAIRS_TUNNEL_CLEARANCE_RANGE_M;
pub use stairs_tunnel::STEP_HEIGHT_RANGE_M as STAIRS_TUNNEL_STEP_HEIGHT_RANGE_M;

use crate::sim::TerrainCollider;
use common::config::SimConfig;
use rand::Rng;

/// Half width (m, along y) of every course's ground pieces; beyond it lies the flat ground.
pub const COURSE_HALF_WIDTH_M: f32 = 3.0;
/// Plateaus before and after an obstacle extend this far from the spawn point (m), beyond what
/// a robot walks in an episode (20 s at ≤ 1 m/s).
pub const COURSE_HALF_LENGTH_M: f32 = 25.0;
/// Ramps and staircases start this far ahead of the spawn point (m).
pub const OBSTACLE_START_M: f32 = 0.5;
/// Half of a tunnel's inner width between its side walls (m): 1.2 m lets a Go2 (0.7 m long)
/// pass sideways.
pub const TUNNEL_HALF_WIDTH_M: f32 = 0.6;
/// A tunnel's side walls run from this x (behind the spawn point) to
/// [`CORRIDOR_PAST_EXIT_M`] past its exit, so the only way along the course is through the
/// tunnel, not around it (m).
pub const CORRIDOR_START_M: f32 = -1.0;
/// How far the side walls continue past the tunnel exit (m).
pub const CORRIDOR_PAST_EXIT_M: f32 = 0.5;
/// Side walls stand at least this high above the highest ground along them (m): more than a
/// Go2 can step over.
pub const WALL_MIN_HEIGHT_M: f32 = 0.5;
/// Thickness of ceilings and walls (m).
pub const SLAB_THICKNESS_M: f32 = 0.1;
/// The base must get this far past an obstacle's far end to count the course as crossed
/// (m): half a Go2's length, so the whole body is through.
pub const EXIT_MARGIN_M: f32 = 0.35;
/// Randomized stair width (Table III) (m).
pub const STAIR_WIDTH_RANGE_M: [f32; 2] = [0.25, 0.3];
/// Randomized distance from the spawn point to the tunnel entrance (Table III) (m).
pub const TUNNEL_START_RANGE_M: [f32; 2] = [0.75, 1.0];
/// Randomized tunnel length (Table III) (m).
pub const TUNNEL_LENGTH_RANGE_M: [f32; 2] = [0.8, 1.2];
/// Tunnel clearance at the obstacle-free entry level (m): a Go2 standing with its default
/// joint angles is 0.40 m high (paper §IV), so it passes untouched.
pub const ENTRY_CLEARANCE_M: f32 = 0.50;

/// The terrain kinds of Table II, and the flat ground of the flat preset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum TerrainKind {
    /// A ramp up, 0.05 → 0.4 rad.
    SlopeUp,
    /// A ramp down, 0.05 → 0.4 rad.
    SlopeDown,
    /// Stairs up, steps 0.05 → 0.15 m.
    StairsUp,
    /// Stairs down, steps 0.05 → 0.15 m.
    StairsDown,
    /// Stairs up under a ceiling parallel to the stair slope plane.
    StairsTunnelUp,
    /// Stairs down under a ceiling parallel to the stair slope plane.
    StairsTunnelDown,
    /// A low ceiling over flat ground, 0.40 → 0.22 m.
    FlatTunnel,
    /// Flat ground (the flat preset; no curriculum).
    Flat,
}

impl TerrainKind {
    /// Number of kinds (the Table II seven and `Flat`).
    pub const COUNT: usize = 8;
    /// Every kind, indexed by `kind as usize`.
    pub const ALL: [TerrainKind; Self::COUNT] = [
        TerrainKind::SlopeUp,
        TerrainKind::SlopeDown,
        TerrainKind::StairsUp,
        TerrainKind::StairsDown,
        TerrainKind::StairsTunnelUp,
        TerrainKind::StairsTunnelDown,
        TerrainKind::FlatTunnel,
        TerrainKind::Flat,
    ];
    /// The crawl mix of Table II with its proportions (they sum to 1).
    pub const CRAWL_MIX: [(TerrainKind, f32); 7] = [
        (TerrainKind::SlopeUp, 0.05),
        (TerrainKind::SlopeDown, 0.05),
        (TerrainKind::StairsUp, 0.20),
        (TerrainKind::StairsDown, 0.15),
        (TerrainKind::StairsTunnelUp, 0.20),
        (TerrainKind::StairsTunnelDown, 0.15),
        (TerrainKind::FlatTunnel, 0.20),
    ];

    /// Name in metrics (`"<name>/<level>"` keys of the episode statistics).
    pub const fn name(self) -> &'static str {
        match self {
            TerrainKind::SlopeUp => "slope_up",
            TerrainKind::SlopeDown => "slope_down",
            TerrainKind::StairsUp => "stairs_up",
            TerrainKind::StairsDown => "stairs_down",
            TerrainKind::StairsTunnelUp => "stairs_tunnel_up",
            TerrainKind::StairsTunnelDown => "stairs_tunnel_down",
            TerrainKind::FlatTunnel => "flat_tunnel",
            TerrainKind::Flat => "flat",
        }
    }

    /// The kind of a [`TerrainKind::name`], e.g. `stairs_tunnel_up`.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|kind| kind.name() == name)
    }

    /// Whether the course has a ceiling (its traversals include backward and lateral ones).
    pub const fn is_tunnel(self) -> bool {
        matches!(
            self,
            TerrainKind::StairsTunnelUp | TerrainKind::StairsTunnelDown | TerrainKind::FlatTunnel
        )
    }

    /// The kind of environment `env` of `num_envs` in the crawl mix: environments are dealt
    /// to kinds in contiguous blocks sized by the Table II proportions (as legged_gym deals
    /// terrain columns), so any batch holds the mix as closely as its size allows.
    pub fn for_env(env: usize, num_envs: usize) -> TerrainKind {
        let position = (env as f32 + 0.5) / num_envs.max(1) as f32;
        let mut cumulative = 0.0;
        for (kind, share) in Self::CRAWL_MIX {
            cumulative += share;
            if position < cumulative {
                return kind;
            }
        }
        TerrainKind::FlatTunnel
    }
}

/// How the robot is turned relative to the course direction (+x): in every course the linear
/// command points along +x, so the robot walks forward, backward or sideways through it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Traversal {
    /// Facing +x, command along base +x.
    Forward,
    /// Facing −x, command along base −x.
    Backward,
    /// Left side first: base +y along +x.
    LeftSideFirst,
    /// Right side first: base −y along +x.
    RightSideFirst,
}

impl Traversal {
    /// All traversals, drawn with equal probability.
    pub const ALL: [Traversal; 4] = [
        Traversal::Forward,
        Traversal::Backward,
        Traversal::LeftSideFirst,
        Traversal::RightSideFirst,
    ];

    /// Name for reports.
    pub const fn name(self) -> &'static str {
        match self {
            Traversal::Forward => "forward",
            Traversal::Backward => "backward",
            Traversal::LeftSideFirst => "left_side_first",
            Traversal::RightSideFirst => "right_side_first",
        }
    }

    /// The robot's yaw in the world (rad).
    pub fn yaw_rad(self) -> f32 {
        use std::f32::consts::{FRAC_PI_2, PI};
        match self {
            Traversal::Forward => 0.0,
            Traversal::Backward => PI,
            Traversal::LeftSideFirst => -FRAC_PI_2,
            Traversal::RightSideFirst => FRAC_PI_2,
        }
    }

    /// The unit direction of the course (+x world) in the base frame (x, y).
    pub fn command_direction_base(self) -> [f32; 2] {
        match self {
            Traversal::Forward => [1.0, 0.0],
            Traversal::Backward => [-1.0, 0.0],
            Traversal::LeftSideFirst => [0.0, 1.0],
            Traversal::RightSideFirst => [0.0, -1.0],
        }
    }

    /// A uniformly drawn traversal.
    pub fn sample(rng: &mut impl Rng) -> Traversal {
        Self::ALL[rng.random_range(0..Self::ALL.len())]
    }

    /// The fixed traversals of `count` environments in the proportions of `shares` (weights
    /// in the order of [`Self::ALL`], `sim.traversal_shares`), interleaved so that every run
    /// of consecutive environments holds them in those proportions too (each environment
    /// takes the traversal furthest behind its share: smooth weighted round robin). Equal
    /// shares give forward, backward, left, right, forward, … Kinds hold contiguous blocks
    /// of environments, so every kind gets the shares. Shares are validated by the config
    /// (finite, non-negative, positive sum).
    pub fn fixed_for_envs(count: usize, shares: [f32; 4]) -> Vec<Traversal> {
        let total: f32 = shares.iter().sum();
        let mut assigned = [0usize; 4];
        (0..count)
            .map(|env| {
                let deficit = |t: usize| shares[t] / total * (env + 1) as f32 - assigned[t] as f32;
                let mut chosen = 0;
                for t in 1..Self::ALL.len() {
                    if deficit(t) > deficit(chosen) {
                        chosen = t;
                    }
                }
                assigned[chosen] += 1;
                Self::ALL[chosen]
            })
            .collect()
    }
}

/// The exact ground height of a course as a function of x (piecewise linear, steps as
/// vertical jumps), valid for |y| ≤ [`COURSE_HALF_WIDTH_M`]; outside it the ground is z = 0.
/// Ceilings are not part of it (it is what a height field of the ground would hold).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GroundProfile {
    /// Knots (x, z), x non-decreasing; a repeated x is a step. Before the first knot the
    /// height is the first knot's, after the last the last knot's; empty means z = 0.
    knots: Vec<[f32; 2]>,
}

impl GroundProfile {
    /// Flat ground at z = 0.
    pub fn flat() -> Self {
        Self::default()
    }

    /// A profile through `knots` (x, z) with non-decreasing x.
    pub fn from_knots(knots: Vec<[f32; 2]>) -> Self {
        Self { knots }
    }

    /// Ground height (m) at (x, y).
    pub fn height_m(&self, x_m: f32, y_m: f32) -> f32 {
        if y_m.abs() > COURSE_HALF_WIDTH_M || self.knots.is_empty() {
            return 0.0;
        }
        let after = self.knots.partition_point(|knot| knot[0] <= x_m);
        if after == 0 {
            return self.knots[0][1];
        }
        let [x0, z0] = self.knots[after - 1];
        match self.knots.get(after) {
            None => z0,
            Some(&[x1, z1]) => z0 + (z1 - z0) * (x_m - x0) / (x1 - x0),
        }
    }
}

/// A tunnel's span along the course and its clearance (the curriculum parameter).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TunnelSpan {
    /// Entrance, distance from the spawn point along +x (m).
    pub start_m: f32,
    /// Exit (m).
    pub end_m: f32,
    /// Ceiling height above the ground (flat tunnel) or above the stair slope plane (m).
    pub clearance_m: f32,
}

/// One environment's course: its colliders and what the environment needs to know of it.
#[derive(Debug, Clone, PartialEq)]
pub struct TerrainCourse {
    /// The terrain kind.
    pub kind: TerrainKind,
    /// The curriculum level it was built for.
    pub level: usize,
    /// The static colliders, ground half-space first.
    pub colliders: Vec<TerrainCollider>,
    /// The ground height under any point.
    pub ground: GroundProfile,
    /// Walking this far along +x from the spawn point crosses the obstacle (m): the
    /// curriculum's promotion distance.
    pub length_m: f32,
    /// The tunnel, for tunnel kinds.
    pub tunnel: Option<TunnelSpan>,
    /// The staircase, for stairs kinds.
    pub stairs: Option<StairSpec>,
    /// The ramp angle (rad, positive), for slopes.
    pub slope_rad: Option<f32>,
}

/// A staircase's geometry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StairSpec {
    /// x of the first riser (m).
    pub start_m: f32,
    /// Stair width, the run of one step (m).
    pub width_m: f32,
    /// Step height (m).
    pub height_m: f32,
    /// Number of steps.
    pub steps: usize,
    /// Whether the stairs climb along +x.
    pub up: bool,
}

impl StairSpec {
    /// Height (m) at `x_m` of the stair slope plane: the plane through the steps' upper
    /// corner lines, from which stairs-tunnel clearances are measured (paper §III-D).
    pub fn slope_plane_m(&self, x_m: f32) -> f32 {
        let slope = self.height_m / self.width_m;
        if self.up {
            self.height_m + slope * (x_m - self.start_m)
        } else {
            self.steps as f32 * self.height_m - slope * (x_m - self.start_m)
        }
    }
}

impl TerrainCourse {
    /// Flat ground (the flat preset).
    pub fn flat() -> Self {
        Self {
            kind: TerrainKind::Flat,
            level: 0,
            colliders: vec![TerrainCollider::flat_ground()],
            ground: GroundProfile::flat(),
            length_m: 0.0,
            tunnel: None,
            stairs: None,
            slope_rad: None,
        }
    }

    /// Builds a course of `kind` at curriculum `level` of `scale` (clamped to its last
    /// level), drawing the Table III terrain parameters from `rng`.
    pub fn generate(
        kind: TerrainKind,
        level: usize,
        scale: LevelScale,
        rng: &mut impl Rng,
    ) -> TerrainCourse {
        let level = level.min(scale.count().saturating_sub(1));
        let mut course = Self::generate_at_difficulty(kind, scale.difficulty(level), rng);
        course.level = level;
        course
    }

    /// Builds a course of `kind` at `difficulty` in [−1, 1] (clamped): 0 is Table II's
    /// easiest, 1 its hardest, −1 the obstacle-free entry level ([`LevelScale`]), drawing the
    /// Table III terrain parameters from `rng`. Evaluation uses it to build a tunnel of a
    /// given height; the course's `level` is 0.
    pub fn generate_at_difficulty(
        kind: TerrainKind,
        difficulty: f32,
        rng: &mut impl Rng,
    ) -> TerrainCourse {
        let difficulty = difficulty.clamp(-1.0, 1.0);
        match kind {
            TerrainKind::SlopeUp => slope::build(difficulty, true),
            TerrainKind::SlopeDown => slope::build(difficulty, false),
            TerrainKind::StairsUp => stairs::build(difficulty, true, rng),
            TerrainKind::StairsDown => stairs::build(difficulty, false, rng),
            TerrainKind::StairsTunnelUp => stairs_tunnel::build(difficulty, true, rng),
            TerrainKind::StairsTunnelDown => stairs_tunnel::build(difficulty, false, rng),
            TerrainKind::FlatTunnel => flat_tunnel::build(difficulty, rng),
            TerrainKind::Flat => TerrainCourse::flat(),
        }
    }
}

/// How curriculum levels map to terrain difficulty: `entry_levels` levels below Table II's
/// easiest, from no obstacle at level 0 up to it, then `table_levels` levels spanning
/// Table II from its easiest to its hardest (`SimConfig::curriculum_entry_levels`,
/// `SimConfig::curriculum_levels`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LevelScale {
    /// Levels below Table II's easiest.
    pub entry_levels: usize,
    /// Levels spanning Table II (at least 1).
    pub table_levels: usize,
}

impl LevelScale {
    /// The scale a run's configuration asks for.
    pub fn from_config(sim: &SimConfig) -> Self {
        Self {
            entry_levels: sim.curriculum_entry_levels,
            table_levels: sim.curriculum_levels,
        }
    }

    /// Table II's ranges alone over `levels` levels (no entry levels).
    pub fn table_ii(levels: usize) -> Self {
        Self {
            entry_levels: 0,
            table_levels: levels,
        }
    }

    /// Number of levels.
    pub fn count(self) -> usize {
        self.entry_levels + self.table_levels
    }

    /// The difficulty of `level`: −1 at level 0 when there are entry levels (no obstacle),
    /// rising evenly to 0 at Table II's easiest (level `entry_levels`), then evenly to 1 at
    /// the last level (a single Table II level is its hardest).
    pub fn difficulty(self, level: usize) -> f32 {
        if level < self.entry_levels {
            return -((self.entry_levels - level) as f32) / self.entry_levels as f32;
        }
        let table_level = level - self.entry_levels;
        if self.table_levels > 1 {
            (table_level as f32 / (self.table_levels - 1) as f32).min(1.0)
        } else {
            1.0
        }
    }
}

/// A curriculum parameter at signed `difficulty` ([`LevelScale::difficulty`]): from `entry`
/// (−1) to Table II's easiest `range[0]` (0), then to its hardest `range[1]` (1).
pub(crate) fn at_difficulty(entry: f32, range: [f32; 2], difficulty: f32) -> f32 {
    if difficulty < 0.0 {
        lerp(range[0], entry, -difficulty)
    } else {
        lerp(range[0], range[1], difficulty)
    }
}

/// Linear interpolation from `easy` (difficulty 0) to `hard` (difficulty 1).
pub(crate) fn lerp(easy: f32, hard: f32, difficulty: f32) -> f32 {
    easy + (hard - easy) * difficulty.clamp(0.0, 1.0)
}

/// Uniform draw in `range`.
pub(crate) fn uniform(rng: &mut impl Rng, range: [f32; 2]) -> f32 {
    rng.random_range(range[0]..=range[1])
}

/// An axis-aligned box from its corner coordinates (m).
pub(crate) fn box_between(min: [f32; 3], max: [f32; 3]) -> TerrainCollider {
    TerrainCollider::Box {
        center_m: std::array::from_fn(|i| 0.5 * (min[i] + max[i])),
        half_extents_m: std::array::from_fn(|i| 0.5 * (max[i] - min[i])),
        yaw_rad: 0.0,
    }
}

/// A slab whose face (its top when `below`, its bottom otherwise) is the plane strip
/// z = `z_start` + slope·(x − `x_start`) for x in [`x_start`, `x_end`], |y| ≤ `half_width`,
/// `thickness` thick on the far side of the face. Built as a [`TerrainCollider::TiltedBox`].
pub(crate) fn sloped_slab(
    x_start: f32,
    x_end: f32,
    z_start: f32,
    z_end: f32,
    half_width: f32,
    thickness: f32,
    below: bool,
) -> TerrainCollider {
    let run = x_end - x_start;
    let rise = z_end - z_start;
    let angle = rise.atan2(run);
    // The face's normal pointing out of the box: up for a ramp (box below), down for a
    // ceiling (box above). Rotation R_y(−angle) takes box x to (cos, 0, sin)·, z to
    // (−sin, 0, cos).
    let up_normal = [-angle.sin(), 0.0, angle.cos()];
    let side = if below { -1.0 } else { 1.0 };
    let half_thickness = 0.5 * thickness;
    let face_centre = [0.5 * (x_start + x_end), 0.0, 0.5 * (z_start + z_end)];
    TerrainCollider::TiltedBox {
        center_m: std::array::from_fn(|i| face_centre[i] + side * half_thickness * up_normal[i]),
        half_extents_m: [0.5 * run.hypot(rise), half_width, half_thickness],
        yaw_rad: 0.0,
        pitch_rad: -angle,
    }
}

/// The two side walls of a tunnel corridor from [`CORRIDOR_START_M`] to
/// [`CORRIDOR_PAST_EXIT_M`] past `tunnel_end` (x), from z = 0 up to `ceiling_top` or
/// [`WALL_MIN_HEIGHT_M`] above the highest ground along them, whichever is higher (m).
pub(crate) fn tunnel_walls(
    tunnel_end: f32,
    ceiling_top: f32,
    ground: &GroundProfile,
) -> [TerrainCollider; 2] {
    let (start, end) = (CORRIDOR_START_M, tunnel_end + CORRIDOR_PAST_EXIT_M);
    let highest_ground = ground
        .knots
        .iter()
        .filter(|knot| knot[0] >= start && knot[0] <= end)
        .map(|knot| knot[1])
        .chain([ground.height_m(start, 0.0), ground.height_m(end, 0.0)])
        .fold(0.0_f32, f32::max);
    let top = ceiling_top.max(highest_ground + WALL_MIN_HEIGHT_M);
    let inner = TUNNEL_HALF_WIDTH_M;
    let outer = TUNNEL_HALF_WIDTH_M + SLAB_THICKNESS_M;
    [
        box_between([start, inner, 0.0], [end, outer, top]),
        box_between([start, -outer, 0.0], [end, -inner, top]),
    ]
}

#[cfg(test)]
mod tests;
