//! The critic's privileged views of the surroundings (SPEC §3, §8): polar point clouds
//! (eq. 4–6, PPL), the same rays as Cartesian points ("w/o PCT"), legged_gym's elevation
//! map (the baseline) and four depth images (DIS).
//!
//! # Polar point cloud layout
//! Rays leave the base centre in fixed base-frame directions. Each half holds
//! [`SCAN_POLAR_STEPS`] × [`SCAN_AZIMUTH_STEPS`] = 720 ranges at
//! `index = polar_index × 24 + azimuth_index` ([`scan_index`]); every angle is a bin centre:
//! - ground half: α = −88.5° + 3°·polar_index (index 0 is 1.5° below the horizontal, polar
//!   index 29 is 1.5° from straight down), direction (sin|α| cos β, sin|α| sin β, −cos α);
//! - space half: α = 1.5° + 3°·polar_index (index 0 is 1.5° from straight up, polar index 29
//!   is 1.5° above the horizontal), direction (sin α cos β, sin α sin β, cos α);
//! - both: β = 15°·azimuth_index, counter-clockwise from base +x (0° ahead, 90° left).
//!
//! Bin centres keep the 24 azimuths of the first and last polar bins distinct rays (edges
//! would cast the vertical ray 24 times) and make the halves mirror images. The value is the
//! distance to the first terrain surface, clipped to [`SCAN_MAX_RANGE_M`]; misses read 1 m.
//!
//! # Depth images (DIS)
//! Four pinhole cameras at the base centre look front, rear, left and right (base yaw 0°,
//! 180°, 90°, −90°), each with a 90° × 90° field of view of 16 × 16 pixels. Pixel (row r,
//! column u), row 0 at the top and column 0 at the camera's left, looks along the camera-frame
//! direction (forward 1, right t_h, up t_v) with t_h = (u + ½)/8 − 1 and t_v = 1 − (r + ½)/8
//! (pixel centres). Its value is the depth of the first terrain surface along the camera's
//! optical axis (the distance along the ray times the cosine between ray and axis, what a
//! depth camera measures), clipped to 1 m ([`SCAN_MAX_RANGE_M`]; misses read 1 m). Rows 8–15
//! (below the horizon) form the ground half, rows 0–7 the space half
//! ([`common::layout::DEPTH_HALF_DIM`] documents the order). Unlike the scans they see
//! nothing within 45° of straight up or down: the smaller perception range the paper names
//! as DIS's weakness (§IV-B).
//!
//! # Cost
//! The scanner does not walk rapier's query pipeline per ray: it first keeps the terrain
//! colliders whose bounding box reaches within 1 m of the base (a handful on any course),
//! then casts every ray against those directly: exact slab tests for axis-aligned boxes
//! (steps, walls, flat ceilings; structure-of-arrays, vectorized) and, in the box frame, for
//! rotated boxes (ramps, sloped ceilings), a plane test for the ground half-space, and a
//! bounding-box test before parry's exact cast for anything else (meshes, height fields).
//! The result equals [`Go2World::cast_terrain_ray`] on every course (tested). The depth
//! cameras' pixels are cast the same way.

use crate::sim::Go2World;
use crate::terrain::GroundProfile;
use common::config::PrivilegedView;
pub use common::layout::{CARTESIAN_HALF_DIM, ELEVATION_MAP_DIM};
use common::layout::{
    DEPTH_CAMERAS, DEPTH_HALF_DIM, DEPTH_HALF_ROWS, DEPTH_IMAGE_SIDE, SCAN_AZIMUTH_STEPS,
    SCAN_HALF_DIM, SCAN_MAX_RANGE_M, SCAN_POLAR_STEPS,
};
use parry3d::math::Vec4;
use rapier3d::prelude::*;

/// Polar-angle step (3°) and azimuth step (15°) (rad).
pub const POLAR_STEP_RAD: f32 = 3.0 * std::f32::consts::PI / 180.0;
/// Azimuth step (rad).
pub const AZIMUTH_STEP_RAD: f32 = 15.0 * std::f32::consts::PI / 180.0;
/// x offsets of the elevation-map points in the yaw frame (legged_gym `measured_points_x`).
pub const ELEVATION_POINTS_X_M: [f32; 17] = [
    -0.8, -0.7, -0.6, -0.5, -0.4, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8,
];
/// y offsets of the elevation-map points (legged_gym `measured_points_y`).
pub const ELEVATION_POINTS_Y_M: [f32; 11] =
    [-0.5, -0.4, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3, 0.4, 0.5];
/// At most this many terrain colliders of one form (boxes, rotated boxes, …) near the base
/// are cast against directly; a scene with more falls back to rapier's query pipeline.
const MAX_NEAR_COLLIDERS: usize = 48;

/// The terrain colliders near the base, in the forms their rays are cast against, with
/// coordinates relative to the scan origin. Axis-aligned boxes are kept as
/// structure-of-arrays so that one ray is tested against all of them in a loop the compiler
/// vectorizes.
struct NearTerrain<'a> {
    /// Axis-aligned boxes (yaw-free steps, walls, flat ceilings) in lanes of 4: min x, y, z
    /// and max x, y, z corners minus the origin. Unused lanes hold a box far out of range.
    aligned_count: usize,
    aligned: [[Vec4; 6]; MAX_NEAR_COLLIDERS / 4],
    /// Rotated boxes (ramps, sloped ceilings): box-from-world rotation, the origin in the
    /// box frame, half extents.
    oriented: [(Rotation, Vector, Vector); MAX_NEAR_COLLIDERS],
    oriented_count: usize,
    /// Half-spaces: outward normal and the origin's height above the plane.
    half_spaces: [(Vector, f32); MAX_NEAR_COLLIDERS],
    half_space_count: usize,
    /// Anything else (meshes, height fields): bounding box relative to the origin, then
    /// parry's exact cast.
    others: [Option<(&'a Collider, Vector, Vector)>; MAX_NEAR_COLLIDERS],
    other_count: usize,
}

impl<'a> NearTerrain<'a> {
    fn new() -> Self {
        Self {
            aligned_count: 0,
            aligned: [[Vec4::splat(FAR_AWAY_M); 6]; MAX_NEAR_COLLIDERS / 4],
            oriented: [(Rotation::IDENTITY, Vector::ZERO, Vector::ZERO); MAX_NEAR_COLLIDERS],
            oriented_count: 0,
            half_spaces: [(Vector::ZERO, 0.0); MAX_NEAR_COLLIDERS],
            half_space_count: 0,
            others: [None; MAX_NEAR_COLLIDERS],
            other_count: 0,
        }
    }

    /// Adds a collider whose world bounding box is [mins, maxs]; false when its form is full.
    fn push(&mut self, collider: &'a Collider, origin: Vector, mins: Vector, maxs: Vector) -> bool {
        let pose = collider.position();
        let q = pose.rotation;
        let shape = collider.shape();
        if let Some(cuboid) = shape.as_cuboid() {
            let aligned = q.x.abs() < 1e-7 && q.y.abs() < 1e-7 && q.z.abs() < 1e-7;
            if aligned {
                if self.aligned_count == MAX_NEAR_COLLIDERS {
                    return false;
                }
                let (low, high) = ((mins - origin).to_array(), (maxs - origin).to_array());
                let (chunk, lane) = (self.aligned_count / 4, self.aligned_count % 4);
                for axis in 0..3 {
                    self.aligned[chunk][axis][lane] = low[axis];
                    self.aligned[chunk][3 + axis][lane] = high[axis];
                }
                self.aligned_count += 1;
            } else {
                if self.oriented_count == MAX_NEAR_COLLIDERS {
                    return false;
                }
                let inverse = q.inverse();
                self.oriented[self.oriented_count] = (
                    inverse,
                    inverse * (origin - pose.translation),
                    cuboid.half_extents,
                );
                self.oriented_count += 1;
            }
            return true;
        }
        if let Some(half_space) = shape.as_halfspace() {
            if self.half_space_count == MAX_NEAR_COLLIDERS {
                return false;
            }
            let normal = q * half_space.normal;
            self.half_spaces[self.half_space_count] =
                (normal, normal.dot(origin - pose.translation));
            self.half_space_count += 1;
            return true;
        }
        if self.other_count == MAX_NEAR_COLLIDERS {
            return false;
        }
        self.others[self.other_count] = Some((collider, mins - origin, maxs - origin));
        self.other_count += 1;
        true
    }

    /// Distance along the unit world `direction` from the origin to the first solid, clipped
    /// to `max_range` (0 from inside a solid, as parry's `solid` casts).
    fn cast(&self, origin: Vector, direction: Vector, max_range: f32) -> f32 {
        let inverse = direction.recip();
        let [ix, iy, iz] = inverse.to_array();
        let mut best = max_range;
        // Four boxes per iteration: the slab test in SIMD lanes.
        let (ix4, iy4, iz4) = (Vec4::splat(ix), Vec4::splat(iy), Vec4::splat(iz));
        let mut best4 = Vec4::splat(max_range);
        for [low_x, low_y, low_z, high_x, high_y, high_z] in
            &self.aligned[..self.aligned_count.div_ceil(4)]
        {
            let (x1, x2) = (*low_x * ix4, *high_x * ix4);
            let (y1, y2) = (*low_y * iy4, *high_y * iy4);
            let (z1, z2) = (*low_z * iz4, *high_z * iz4);
            let entry = x1.min(x2).max(y1.min(y2)).max(z1.min(z2).max(Vec4::ZERO));
            let exit = x1.max(x2).min(y1.max(y2)).min(z1.max(z2));
            best4 = best4.min(Vec4::select(entry.cmple(exit), entry, Vec4::INFINITY));
        }
        best = best.min(best4.min_element());
        for (inverse_rotation, local_origin, half) in &self.oriented[..self.oriented_count] {
            let local_inverse = (*inverse_rotation * direction).recip();
            let low = (-*half - *local_origin) * local_inverse;
            let high = (*half - *local_origin) * local_inverse;
            let entry = low.min(high).max_element().max(0.0);
            let exit = low.max(high).min_element();
            if entry <= exit {
                best = best.min(entry);
            }
        }
        for (normal, height) in &self.half_spaces[..self.half_space_count] {
            if *height <= 0.0 {
                return 0.0;
            }
            let approach = -normal.dot(direction);
            if approach > 0.0 && *height < best * approach {
                best = height / approach;
            }
        }
        for (collider, mins, maxs) in self.others[..self.other_count].iter().flatten() {
            let low = *mins * inverse;
            let high = *maxs * inverse;
            let entry = low.min(high).max_element().max(0.0);
            let exit = low.max(high).min_element();
            if entry > exit || entry >= best {
                continue;
            }
            let ray = Ray::new(origin, direction);
            if let Some(distance) = collider
                .shape()
                .cast_ray(collider.position(), &ray, best, true)
            {
                best = best.min(distance);
            }
        }
        best.min(max_range)
    }
}

/// Coordinate of the padding boxes in unused SIMD lanes (m): never within a scan's range.
const FAR_AWAY_M: f32 = 1.0e9;

/// The world-from-base rotation of a unit quaternion (x, y, z, w), normalised.
fn base_rotation([x, y, z, w]: [f32; 4]) -> Rotation {
    Rotation::from_xyzw(x, y, z, w).normalize()
}

/// Casts rays from one origin into the terrain: against the colliders whose bounding boxes
/// come within `radius_m` of the origin ([`NearTerrain`]), or through rapier's query pipeline
/// when there are more of one form than it holds.
struct TerrainCaster<'a> {
    world: &'a Go2World,
    origin_m: [f32; 3],
    near: Option<NearTerrain<'a>>,
}

impl<'a> TerrainCaster<'a> {
    fn new(world: &'a Go2World, origin_m: [f32; 3], radius_m: f32) -> Self {
        let origin = Vector::from_array(origin_m);
        let physics = world.physics();
        let mut near = Some(NearTerrain::new());
        for (_, collider) in physics.colliders.iter() {
            // Terrain colliders hang on the fixed ground body; the robot's on dynamic links.
            let is_terrain = collider
                .parent()
                .and_then(|parent| physics.bodies.get(parent))
                .is_some_and(|body| body.is_fixed());
            if !is_terrain {
                continue;
            }
            let aabb = collider.compute_aabb();
            let closest = origin.clamp(aabb.mins, aabb.maxs);
            if closest.distance_squared(origin) > radius_m * radius_m {
                continue;
            }
            if let Some(terrain) = &mut near {
                if !terrain.push(collider, origin, aabb.mins, aabb.maxs) {
                    near = None;
                    break;
                }
            }
        }
        Self {
            world,
            origin_m,
            near,
        }
    }

    /// Distance along the unit world `direction` to the first terrain surface, clipped to
    /// `max_range_m` (no farther than the radius the caster was built for).
    fn cast(&self, direction: Vector, max_range_m: f32) -> f32 {
        match &self.near {
            Some(near) => near.cast(Vector::from_array(self.origin_m), direction, max_range_m),
            None => self
                .world
                .cast_terrain_ray(self.origin_m, direction.to_array(), max_range_m)
                .unwrap_or(max_range_m),
        }
    }
}

/// Which half of the polar point cloud.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScanHalf {
    /// Rays below the horizontal, α ∈ [−90°, 0°).
    Ground,
    /// Rays above the horizontal, α ∈ [0°, 90°).
    Space,
}

/// Index of a ray in its half: `polar_index × 24 + azimuth_index`.
pub const fn scan_index(polar_index: usize, azimuth_index: usize) -> usize {
    polar_index * SCAN_AZIMUTH_STEPS + azimuth_index
}

/// The signed polar angle α (rad, SPEC §3) of a polar index: the bin centre.
pub fn polar_angle_rad(half: ScanHalf, polar_index: usize) -> f32 {
    let centre = (polar_index as f32 + 0.5) * POLAR_STEP_RAD;
    match half {
        ScanHalf::Ground => centre - std::f32::consts::FRAC_PI_2,
        ScanHalf::Space => centre,
    }
}

/// The azimuth β (rad) of an azimuth index.
pub fn azimuth_rad(azimuth_index: usize) -> f32 {
    azimuth_index as f32 * AZIMUTH_STEP_RAD
}

/// The unit direction of a ray in the base frame.
pub fn ray_direction_base(half: ScanHalf, polar_index: usize, azimuth_index: usize) -> [f32; 3] {
    let alpha = polar_angle_rad(half, polar_index);
    let beta = azimuth_rad(azimuth_index);
    let (horizontal, vertical) = (alpha.abs().sin(), alpha.abs().cos());
    let z = match half {
        ScanHalf::Ground => -vertical,
        ScanHalf::Space => vertical,
    };
    [horizontal * beta.cos(), horizontal * beta.sin(), z]
}

/// Base yaw of each depth camera (rad), in [`DEPTH_CAMERAS`]' order: front, rear, left,
/// right.
pub const DEPTH_CAMERA_YAWS_RAD: [f32; DEPTH_CAMERAS] = [
    0.0,
    std::f32::consts::PI,
    std::f32::consts::FRAC_PI_2,
    -std::f32::consts::FRAC_PI_2,
];

/// The tangents (t_h to the camera's right, t_v up) of pixel (`row`, `column`) of a 16 × 16
/// depth image: its ray is (forward 1, right t_h, up t_v) in the camera frame (module docs).
pub fn depth_pixel_tangents(row: usize, column: usize) -> (f32, f32) {
    let half = (DEPTH_IMAGE_SIDE / 2) as f32;
    let right = (column as f32 + 0.5) / half - 1.0;
    let up = 1.0 - (row as f32 + 0.5) / half;
    (right, up)
}

/// The base-frame direction (x, y, z) of a depth pixel of `camera`, not normalised: its
/// component along the camera's axis is 1, so that the depth of a point on the ray is its
/// parameter along this vector.
pub fn depth_pixel_ray_base(camera: usize, row: usize, column: usize) -> [f32; 3] {
    let (right, up) = depth_pixel_tangents(row, column);
    let (sin, cos) = DEPTH_CAMERA_YAWS_RAD[camera].sin_cos();
    // Camera frame: x forward, y left (= −right), z up; turned by the camera's yaw.
    let left = -right;
    [cos - sin * left, sin + cos * left, up]
}

/// Index of a depth pixel in its half ([`DEPTH_HALF_DIM`]'s order): the half it falls in
/// (rows below the horizon are ground) and `(camera × 8 + row within the half) × 16 +
/// column`.
pub const fn depth_index(camera: usize, row: usize, column: usize) -> (ScanHalf, usize) {
    let (half, local_row) = if row < DEPTH_HALF_ROWS {
        (ScanHalf::Space, row)
    } else {
        (ScanHalf::Ground, row - DEPTH_HALF_ROWS)
    };
    (
        half,
        (camera * DEPTH_HALF_ROWS + local_row) * DEPTH_IMAGE_SIDE + column,
    )
}

/// The fixed rays of the views, in the base frame (they never change, so they are computed
/// once): the 1440 scan directions, ground half first, and the 1024 depth pixels'.
#[derive(Debug, Clone)]
pub struct ScanPattern {
    directions: Vec<Vector>,
    /// Unit directions of the depth pixels, ground half then space half, each in
    /// [`depth_index`]'s order.
    depth_directions: Vec<Vector>,
    /// Per depth pixel, the cosine between its ray and its camera's axis: depth = range ×
    /// cosine.
    depth_axis_cosines: Vec<f32>,
}

/// Farthest a depth pixel's ray reaches before its depth passes 1 m: along the corner
/// pixels' rays, at 1 m divided by their axis cosine.
fn depth_cast_radius_m() -> f32 {
    let (right, up) = depth_pixel_tangents(0, 0);
    SCAN_MAX_RANGE_M * (1.0 + right * right + up * up).sqrt()
}

impl Default for ScanPattern {
    fn default() -> Self {
        Self::new()
    }
}

impl ScanPattern {
    /// The pattern of the module docs.
    pub fn new() -> Self {
        let mut directions = Vec::with_capacity(2 * SCAN_HALF_DIM);
        for half in [ScanHalf::Ground, ScanHalf::Space] {
            for polar in 0..SCAN_POLAR_STEPS {
                for azimuth in 0..SCAN_AZIMUTH_STEPS {
                    directions.push(Vector::from_array(ray_direction_base(half, polar, azimuth)));
                }
            }
        }
        let mut depth_directions = vec![Vector::ZERO; 2 * DEPTH_HALF_DIM];
        let mut depth_axis_cosines = vec![0.0; 2 * DEPTH_HALF_DIM];
        for camera in 0..DEPTH_CAMERAS {
            for row in 0..DEPTH_IMAGE_SIDE {
                for column in 0..DEPTH_IMAGE_SIDE {
                    let (half, index) = depth_index(camera, row, column);
                    let slot = match half {
                        ScanHalf::Ground => index,
                        ScanHalf::Space => DEPTH_HALF_DIM + index,
                    };
                    let ray = Vector::from_array(depth_pixel_ray_base(camera, row, column));
                    depth_directions[slot] = ray.normalize();
                    depth_axis_cosines[slot] = 1.0 / ray.length();
                }
            }
        }
        Self {
            directions,
            depth_directions,
            depth_axis_cosines,
        }
    }

    /// Base-frame directions of one half, in index order.
    pub fn half(&self, half: ScanHalf) -> &[Vector] {
        match half {
            ScanHalf::Ground => &self.directions[..SCAN_HALF_DIM],
            ScanHalf::Space => &self.directions[SCAN_HALF_DIM..],
        }
    }

    /// Casts every ray from `origin_m` with the base orientation `orientation_xyzw`
    /// (world-from-base) into `world`'s terrain and writes the clipped ranges (m): 720 into
    /// each of `ground_out` and `space_out`.
    ///
    /// # Panics
    /// If an output is shorter than 720 (a programming error).
    pub fn polar_scan(
        &self,
        world: &Go2World,
        origin_m: [f32; 3],
        orientation_xyzw: [f32; 4],
        ground_out: &mut [f32],
        space_out: &mut [f32],
    ) {
        let rotation = base_rotation(orientation_xyzw);
        let caster = TerrainCaster::new(world, origin_m, SCAN_MAX_RANGE_M);
        let outputs = [
            (ScanHalf::Ground, &mut ground_out[..SCAN_HALF_DIM]),
            (ScanHalf::Space, &mut space_out[..SCAN_HALF_DIM]),
        ];
        for (half, out) in outputs {
            for (range, direction) in out.iter_mut().zip(self.half(half)) {
                *range = caster.cast(rotation * *direction, SCAN_MAX_RANGE_M);
            }
        }
    }

    /// Renders the four depth images (the module docs' DIS view) from `origin_m` with the
    /// base orientation `orientation_xyzw` (world-from-base) in `world`'s terrain: 512 depths
    /// (m) into each of `ground_out` and `space_out`, in [`depth_index`]'s order.
    ///
    /// # Panics
    /// If an output is shorter than 512 (a programming error).
    pub fn depth_images(
        &self,
        world: &Go2World,
        origin_m: [f32; 3],
        orientation_xyzw: [f32; 4],
        ground_out: &mut [f32],
        space_out: &mut [f32],
    ) {
        let rotation = base_rotation(orientation_xyzw);
        let caster = TerrainCaster::new(world, origin_m, depth_cast_radius_m());
        let (ground_rays, space_rays) = self.depth_directions.split_at(DEPTH_HALF_DIM);
        let (ground_cosines, space_cosines) = self.depth_axis_cosines.split_at(DEPTH_HALF_DIM);
        let outputs = [
            (
                &mut ground_out[..DEPTH_HALF_DIM],
                ground_rays,
                ground_cosines,
            ),
            (&mut space_out[..DEPTH_HALF_DIM], space_rays, space_cosines),
        ];
        for (out, rays, cosines) in outputs {
            for ((depth, direction), &cosine) in out.iter_mut().zip(rays).zip(cosines) {
                let reach = SCAN_MAX_RANGE_M / cosine;
                *depth = (caster.cast(rotation * *direction, reach) * cosine).min(SCAN_MAX_RANGE_M);
            }
        }
    }

    /// The Cartesian form of one half's ranges ("w/o PCT"): for ray i, the point
    /// range × direction in the base frame at `out[3i..3i + 3]` (x, y, z, m).
    ///
    /// # Panics
    /// If `ranges` is shorter than 720 or `out` than 2160.
    pub fn cartesian_points(&self, half: ScanHalf, ranges: &[f32], out: &mut [f32]) {
        for ((point, direction), range) in out[..CARTESIAN_HALF_DIM]
            .chunks_exact_mut(3)
            .zip(self.half(half))
            .zip(ranges)
        {
            point.copy_from_slice(&(*direction * *range).to_array());
        }
    }
}

/// legged_gym's elevation map (the baseline's z_g input): for each of the 17 × 11 points
/// (x offsets [`ELEVATION_POINTS_X_M`], y offsets [`ELEVATION_POINTS_Y_M`], turned by the
/// base yaw only, about the base position) the height of the base above the ground there
/// (m), at `out[ix × 11 + iy]` (legged_gym's order). The ground is the course's exact
/// profile: ceilings are not ground, as in a height field.
///
/// # Panics
/// If `out` is shorter than 187.
pub fn elevation_map(
    ground: &GroundProfile,
    base_position_m: [f32; 3],
    yaw_rad: f32,
    out: &mut [f32],
) {
    let (sin, cos) = yaw_rad.sin_cos();
    for (ix, dx) in ELEVATION_POINTS_X_M.iter().enumerate() {
        for (iy, dy) in ELEVATION_POINTS_Y_M.iter().enumerate() {
            let x = base_position_m[0] + cos * dx - sin * dy;
            let y = base_position_m[1] + sin * dx + cos * dy;
            out[ix * ELEVATION_POINTS_Y_M.len() + iy] = base_position_m[2] - ground.height_m(x, y);
        }
    }
}

/// Writes the privileged view of `world`'s robot as it is now (its last state): `ground_out`
/// and `space_out` have the lengths of [`PrivilegedView::half_dims`]; `ground` is the course's ground
/// profile (the elevation map's heights).
pub fn write_view(
    view: PrivilegedView,
    pattern: &ScanPattern,
    world: &Go2World,
    ground: &GroundProfile,
    ground_out: &mut [f32],
    space_out: &mut [f32],
) {
    let state = world.state();
    let (position, orientation) = (state.base_position_m, state.base_orientation_xyzw);
    match view {
        PrivilegedView::PolarPointCloud => {
            pattern.polar_scan(world, position, orientation, ground_out, space_out);
        }
        PrivilegedView::CartesianPointCloud => {
            let mut ground_ranges = [0.0; SCAN_HALF_DIM];
            let mut space_ranges = [0.0; SCAN_HALF_DIM];
            pattern.polar_scan(
                world,
                position,
                orientation,
                &mut ground_ranges,
                &mut space_ranges,
            );
            pattern.cartesian_points(ScanHalf::Ground, &ground_ranges, ground_out);
            pattern.cartesian_points(ScanHalf::Space, &space_ranges, space_out);
        }
        PrivilegedView::ElevationMap => {
            let forward = base_rotation(orientation) * Vector::X;
            elevation_map(ground, position, forward.y.atan2(forward.x), ground_out);
        }
        PrivilegedView::DepthImages => {
            pattern.depth_images(world, position, orientation, ground_out, space_out);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{RobotDescription, TerrainCollider};
    use crate::terrain::{LevelScale, TerrainCourse, TerrainKind};
    use common::config::SimConfig;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn world_on(terrain: &[TerrainCollider]) -> Go2World {
        Go2World::new(&RobotDescription::go2(), &SimConfig::default(), terrain)
            .expect("world builds")
    }

    /// Ground at z = 0 and a ceiling slab with its underside at `ceiling_m`, far wider than
    /// the scan.
    fn tunnel(ceiling_m: f32) -> Vec<TerrainCollider> {
        vec![
            TerrainCollider::flat_ground(),
            TerrainCollider::Box {
                center_m: [0.0, 0.0, ceiling_m + 0.05],
                half_extents_m: [5.0, 5.0, 0.05],
                yaw_rad: 0.0,
            },
        ]
    }

    fn scan(world: &Go2World, origin: [f32; 3], q: [f32; 4]) -> (Vec<f32>, Vec<f32>) {
        let mut ground = vec![0.0; SCAN_HALF_DIM];
        let mut space = vec![0.0; SCAN_HALF_DIM];
        ScanPattern::new().polar_scan(world, origin, q, &mut ground, &mut space);
        (ground, space)
    }

    #[test]
    fn index_order_and_angles_are_as_documented() {
        assert_eq!(scan_index(0, 0), 0);
        assert_eq!(scan_index(1, 0), 24);
        assert_eq!(scan_index(29, 23), 719);
        let degrees = |rad: f32| rad.to_degrees();
        assert!((degrees(polar_angle_rad(ScanHalf::Ground, 0)) + 88.5).abs() < 1e-4);
        assert!((degrees(polar_angle_rad(ScanHalf::Ground, 29)) + 1.5).abs() < 1e-4);
        assert!((degrees(polar_angle_rad(ScanHalf::Space, 0)) - 1.5).abs() < 1e-4);
        assert!((degrees(azimuth_rad(6)) - 90.0).abs() < 1e-4);
        // β = 90° is base +y (left); the last ground polar bin points nearly straight down.
        let left = ray_direction_base(ScanHalf::Ground, 0, 6);
        assert!(left[1] > 0.99 && left[2] < 0.0);
        let down = ray_direction_base(ScanHalf::Ground, 29, 0);
        assert!(down[2] < -0.99);
        // eq. 4–5 recover the angles from the direction.
        for polar in [0, 7, 29] {
            for azimuth in [0, 5, 13, 23] {
                for half in [ScanHalf::Ground, ScanHalf::Space] {
                    let [x, y, z] = ray_direction_base(half, polar, azimuth);
                    let alpha = (x.hypot(y) / z).atan();
                    let alpha_expected = polar_angle_rad(half, polar);
                    let alpha_eq4 = if half == ScanHalf::Ground {
                        -alpha.abs()
                    } else {
                        alpha
                    };
                    assert!((alpha_eq4 - alpha_expected).abs() < 1e-4);
                    let beta = y.atan2(x).rem_euclid(std::f32::consts::TAU);
                    assert!((beta - azimuth_rad(azimuth)).abs() < 1e-4);
                }
            }
        }
    }

    #[test]
    fn level_base_in_a_flat_tunnel_sees_the_analytic_ranges() {
        let (ceiling, base_height) = (0.6, 0.25);
        let world = world_on(&tunnel(ceiling));
        let (ground, space) = scan(&world, [0.3, -0.2, base_height], [0.0, 0.0, 0.0, 1.0]);
        for polar in 0..SCAN_POLAR_STEPS {
            for azimuth in 0..SCAN_AZIMUTH_STEPS {
                let i = scan_index(polar, azimuth);
                let cos_ground = polar_angle_rad(ScanHalf::Ground, polar).cos();
                let expected_ground = (base_height / cos_ground).min(1.0);
                assert!(
                    (ground[i] - expected_ground).abs() < 1e-4,
                    "ground {polar},{azimuth}: {} vs {expected_ground}",
                    ground[i]
                );
                let cos_space = polar_angle_rad(ScanHalf::Space, polar).cos();
                let expected_space = ((ceiling - base_height) / cos_space).min(1.0);
                assert!(
                    (space[i] - expected_space).abs() < 1e-4,
                    "space {polar},{azimuth}: {} vs {expected_space}",
                    space[i]
                );
            }
        }
        // Without the ceiling every upward ray misses and reads 1 m.
        let open = world_on(&[TerrainCollider::flat_ground()]);
        let (_, space) = scan(&open, [0.0, 0.0, base_height], [0.0, 0.0, 0.0, 1.0]);
        assert!(space.iter().all(|r| *r == SCAN_MAX_RANGE_M));
    }

    #[test]
    fn a_tilted_base_rotates_the_scan_with_it() {
        // Pitched nose-down by 0.6 rad and yawed: each range is the distance along the
        // world-frame direction R·d to the ground plane.
        let base_height = 0.3;
        let world = world_on(&[TerrainCollider::flat_ground()]);
        let rotation = Rotation::from_rotation_z(0.7) * Rotation::from_rotation_y(0.6);
        let q = [rotation.x, rotation.y, rotation.z, rotation.w];
        let (ground, space) = scan(&world, [0.0, 0.0, base_height], q);
        let pattern = ScanPattern::new();
        let mut upward_hits = 0;
        for (half, ranges) in [(ScanHalf::Ground, &ground), (ScanHalf::Space, &space)] {
            for (direction, range) in pattern.half(half).iter().zip(ranges.iter()) {
                let world_z = (rotation * *direction).z;
                let expected = if world_z < 0.0 {
                    (base_height / -world_z).min(1.0)
                } else {
                    1.0
                };
                assert!((range - expected).abs() < 1e-4, "{range} vs {expected}");
                if half == ScanHalf::Space && *range < 1.0 {
                    upward_hits += 1;
                }
            }
        }
        // Tilting lets some base-frame "upward" rays reach the ground.
        assert!(upward_hits > 0);
        // The tilt changes the scan: ground rays ahead (β = 0) shorten, rays behind lengthen.
        let level = scan(&world, [0.0, 0.0, base_height], [0.0, 0.0, 0.0, 1.0]).0;
        let ahead = scan_index(10, 0);
        let behind = scan_index(10, 12);
        assert!(ground[ahead] < level[ahead] && ground[behind] > level[behind]);
    }

    #[test]
    fn the_direct_scan_equals_the_query_pipeline_on_every_course() {
        let pattern = ScanPattern::new();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for kind in TerrainKind::ALL {
            let course = TerrainCourse::generate(kind, 9, LevelScale::table_ii(10), &mut rng);
            let world = world_on(&course.colliders);
            let tunnel_middle = course
                .tunnel
                .map_or(1.5, |tunnel| 0.5 * (tunnel.start_m + tunnel.end_m));
            for x in [0.0, 0.7, tunnel_middle, 2.4] {
                let origin = [x, 0.05, course.ground.height_m(x, 0.05) + 0.15];
                let rotation = Rotation::from_rotation_z(0.4) * Rotation::from_rotation_x(0.2);
                let q = [rotation.x, rotation.y, rotation.z, rotation.w];
                let (ground, space) = scan(&world, origin, q);
                for (half, ranges) in [(ScanHalf::Ground, &ground), (ScanHalf::Space, &space)] {
                    for (direction, range) in pattern.half(half).iter().zip(ranges.iter()) {
                        let expected = world
                            .cast_terrain_ray(origin, (rotation * *direction).to_array(), 1.0)
                            .unwrap_or(1.0);
                        assert!(
                            (range - expected).abs() < 1e-5,
                            "{kind:?} at x {x}: {range} vs {expected}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn cartesian_points_are_the_same_rays() {
        let world = world_on(&tunnel(0.5));
        let (ground, _) = scan(&world, [0.0, 0.0, 0.2], [0.0, 0.0, 0.0, 1.0]);
        let pattern = ScanPattern::new();
        let mut points = vec![0.0; CARTESIAN_HALF_DIM];
        pattern.cartesian_points(ScanHalf::Ground, &ground, &mut points);
        for (i, point) in points.chunks_exact(3).enumerate() {
            let norm = (point[0] * point[0] + point[1] * point[1] + point[2] * point[2]).sqrt();
            assert!((norm - ground[i]).abs() < 1e-5);
            // Points that hit the ground lie on it: 0.2 m below the base.
            if ground[i] < 1.0 {
                assert!((point[2] + 0.2).abs() < 1e-4, "{point:?}");
            }
        }
        assert_eq!(
            PrivilegedView::CartesianPointCloud.half_dims(),
            (2160, 2160)
        );
    }

    fn depth(world: &Go2World, origin: [f32; 3], q: [f32; 4]) -> (Vec<f32>, Vec<f32>) {
        let mut ground = vec![0.0; DEPTH_HALF_DIM];
        let mut space = vec![0.0; DEPTH_HALF_DIM];
        ScanPattern::new().depth_images(world, origin, q, &mut ground, &mut space);
        (ground, space)
    }

    #[test]
    fn depth_pixels_are_laid_out_as_documented() {
        // Front camera, top-left pixel: up and to the left; bottom-right: down and right.
        let [x, y, z] = depth_pixel_ray_base(0, 0, 0);
        assert!((x - 1.0).abs() < 1e-6 && y > 0.9 && z > 0.9);
        let [_, y, z] = depth_pixel_ray_base(0, 15, 15);
        assert!(y < -0.9 && z < -0.9);
        // Rear looks −x, left +y, right −y; a camera's right-hand column turns toward the
        // camera on its right (the left camera's right is the front).
        assert!(depth_pixel_ray_base(1, 7, 7)[0] < -0.99);
        assert!(depth_pixel_ray_base(2, 7, 7)[1] > 0.99);
        assert!(depth_pixel_ray_base(3, 7, 7)[1] < -0.99);
        assert!(depth_pixel_ray_base(2, 7, 15)[0] > 0.9);
        assert!(depth_pixel_ray_base(3, 7, 0)[0] > 0.9);
        // Rows 0–7 are the space half, 8–15 the ground half, each from its top row.
        assert_eq!(depth_index(0, 0, 0), (ScanHalf::Space, 0));
        assert_eq!(depth_index(0, 8, 0), (ScanHalf::Ground, 0));
        assert_eq!(depth_index(1, 9, 3), (ScanHalf::Ground, (8 + 1) * 16 + 3));
        assert_eq!(
            depth_index(3, 15, 15),
            (ScanHalf::Ground, DEPTH_HALF_DIM - 1)
        );
        assert!(depth_pixel_tangents(7, 0).1 > 0.0 && depth_pixel_tangents(8, 0).1 < 0.0);
        assert_eq!(PrivilegedView::DepthImages.half_dims(), (512, 512));
    }

    /// A level base between the ground and a wall ahead, under an open sky: every pixel's
    /// depth is the nearest of the two planes along its ray, measured along the camera's
    /// axis (the wall, square to the front camera, reads one depth wherever it is seen),
    /// clipped at 1 m.
    #[test]
    fn depth_images_see_the_ground_and_a_wall_at_their_analytic_depths() {
        let (height, wall_m) = (0.25, 0.6);
        let world = world_on(&[
            TerrainCollider::flat_ground(),
            TerrainCollider::Box {
                center_m: [wall_m + 0.1, 0.0, 1.0],
                half_extents_m: [0.1, 5.0, 1.0],
                yaw_rad: 0.0,
            },
        ]);
        let (ground, space) = depth(&world, [0.0, 0.0, height], [0.0, 0.0, 0.0, 1.0]);
        let mut wall_pixels = [0usize; DEPTH_CAMERAS];
        for (camera, wall_pixels) in wall_pixels.iter_mut().enumerate() {
            for row in 0..DEPTH_IMAGE_SIDE {
                for column in 0..DEPTH_IMAGE_SIDE {
                    let [x, _, z] = depth_pixel_ray_base(camera, row, column);
                    let to_ground = if z < 0.0 { height / -z } else { f32::INFINITY };
                    let to_wall = if x > 0.0 { wall_m / x } else { f32::INFINITY };
                    let expected = to_ground.min(to_wall).min(1.0);
                    let (half, index) = depth_index(camera, row, column);
                    let value = match half {
                        ScanHalf::Ground => ground[index],
                        ScanHalf::Space => space[index],
                    };
                    // Rendered nearer than the ground or the clip: the wall.
                    if value < to_ground.min(1.0) - 1e-3 {
                        *wall_pixels += 1;
                    }
                    assert!(
                        (value - expected).abs() < 1e-4,
                        "camera {camera} pixel ({row}, {column}): {value} vs {expected}"
                    );
                }
            }
        }
        // The front camera's whole upper half is the wall at 0.6 m; the side cameras see it
        // in their forward columns only; the rear camera not at all.
        assert!(space[..DEPTH_HALF_DIM / 4]
            .iter()
            .all(|d| (d - wall_m).abs() < 1e-4));
        assert!(wall_pixels[0] > 128 && wall_pixels[2] > 0 && wall_pixels[3] > 0);
        assert_eq!(wall_pixels[1], 0);
        assert_eq!(
            wall_pixels[2], wall_pixels[3],
            "left and right mirror each other"
        );
    }

    /// Under a flat ceiling: ground pixels read height / |t_v|, space pixels clearance / t_v
    /// (clipped), in every camera.
    #[test]
    fn depth_images_in_a_flat_tunnel() {
        let (ceiling, height) = (0.5, 0.2);
        let world = world_on(&tunnel(ceiling));
        let (ground, space) = depth(&world, [0.4, 0.1, height], [0.0, 0.0, 0.0, 1.0]);
        for camera in 0..DEPTH_CAMERAS {
            for row in 0..DEPTH_IMAGE_SIDE {
                for column in 0..DEPTH_IMAGE_SIDE {
                    let up = depth_pixel_tangents(row, column).1;
                    let (half, index) = depth_index(camera, row, column);
                    let (value, expected) = match half {
                        ScanHalf::Ground => (ground[index], (height / -up).min(1.0)),
                        ScanHalf::Space => (space[index], ((ceiling - height) / up).min(1.0)),
                    };
                    assert!((value - expected).abs() < 1e-4, "{value} vs {expected}");
                }
            }
        }
    }

    /// The depth images are the query pipeline's ranges along each pixel's ray, times its
    /// axis cosine, on every course, from a tilted and turned base.
    #[test]
    fn the_direct_depth_images_equal_the_query_pipeline_on_every_course() {
        let pattern = ScanPattern::new();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for kind in TerrainKind::ALL {
            let course = TerrainCourse::generate(kind, 9, LevelScale::table_ii(10), &mut rng);
            let world = world_on(&course.colliders);
            let tunnel_middle = course
                .tunnel
                .map_or(1.2, |tunnel| 0.5 * (tunnel.start_m + tunnel.end_m));
            for x in [0.0, 0.8, tunnel_middle, 2.4] {
                let origin = [x, -0.05, course.ground.height_m(x, -0.05) + 0.15];
                let rotation = Rotation::from_rotation_z(-0.5) * Rotation::from_rotation_y(0.25);
                let q = [rotation.x, rotation.y, rotation.z, rotation.w];
                let (ground, space) = depth(&world, origin, q);
                let values = ground.iter().chain(&space);
                for ((value, direction), cosine) in values
                    .zip(&pattern.depth_directions)
                    .zip(&pattern.depth_axis_cosines)
                {
                    let reach = 1.0 / cosine;
                    let range = world
                        .cast_terrain_ray(origin, (rotation * *direction).to_array(), reach)
                        .unwrap_or(reach);
                    let expected = (range * cosine).min(1.0);
                    assert!(
                        (value - expected).abs() < 1e-5,
                        "{kind:?} at x {x}: {value} vs {expected}"
                    );
                }
            }
        }
    }

    #[test]
    fn elevation_map_follows_the_stairs_and_the_yaw() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let course =
            TerrainCourse::generate(TerrainKind::StairsUp, 9, LevelScale::table_ii(10), &mut rng);
        let mut map = vec![0.0; ELEVATION_MAP_DIM];
        let base = [0.3, 0.0, 0.35];
        elevation_map(&course.ground, base, 0.0, &mut map);
        let row = ELEVATION_POINTS_Y_M.len();
        // Behind the robot the ground is at 0; 0.8 m ahead it is on the stairs.
        assert!((map[5] - 0.35).abs() < 1e-6);
        let ahead = map[16 * row + 5];
        let expected = 0.35 - course.ground.height_m(1.1, 0.0);
        assert!((ahead - expected).abs() < 1e-6 && ahead < 0.35 - 0.1);
        // Facing backward, the same point is the last x offset's mirror.
        let mut turned = vec![0.0; ELEVATION_MAP_DIM];
        elevation_map(&course.ground, base, std::f32::consts::PI, &mut turned);
        assert!((turned[5] - ahead).abs() < 1e-5);
        assert_eq!(ELEVATION_POINTS_X_M.len() * row, ELEVATION_MAP_DIM);
    }
}
