//! Static terrain colliders a world is built on: the ground, boxes (steps, walls, tunnel
//! ceilings), triangle meshes and height fields. Terrain generators (Table II) produce lists
//! of these; [`crate::sim::Go2World::new`] turns them into fixed rapier colliders.

use super::SimError;
use rapier3d::prelude::*;

/// One static piece of terrain, in world coordinates (z up).
#[derive(Debug, Clone, PartialEq)]
pub enum TerrainCollider {
    /// The half-space below the plane z = `height_m` (flat ground, infinite extent).
    Ground {
        /// Height of the ground plane (m).
        height_m: f32,
    },
    /// A box: stair steps, walls, tunnel ceilings.
    Box {
        /// Centre (m).
        center_m: [f32; 3],
        /// Half extents along the box axes (m).
        half_extents_m: [f32; 3],
        /// Rotation about the world z axis (rad).
        yaw_rad: f32,
    },
    /// A box turned by `yaw_rad` about the world z axis, then pitched by `pitch_rad` about its
    /// own y axis (rotation = R_z(yaw)·R_y(pitch)): slopes and the sloped ceilings of stairs
    /// tunnels. Cheaper to ray-cast and collide with than a triangle mesh.
    TiltedBox {
        /// Centre (m).
        center_m: [f32; 3],
        /// Half extents along the box axes (m).
        half_extents_m: [f32; 3],
        /// Rotation about the world z axis (rad).
        yaw_rad: f32,
        /// Rotation about the box's y axis after the yaw (rad); positive pitch lowers the
        /// box's +x end (right-hand rule about +y).
        pitch_rad: f32,
    },
    /// A triangle mesh (slopes, arbitrary shapes), vertices in world coordinates.
    TriMesh {
        /// Vertex positions (m).
        vertices_m: Vec<[f32; 3]>,
        /// Triangles as vertex indices, counter-clockwise seen from the solid's outside.
        triangles: Vec<[u32; 3]>,
    },
    /// A regular height grid: `heights_m[row * columns + column]` is the surface height at
    /// x = `center_m[0]` + (column − (columns − 1)/2)·`spacing_m`,
    /// y = `center_m[1]` + (row − (rows − 1)/2)·`spacing_m`.
    HeightField {
        /// Grid centre in the xy plane (m).
        center_m: [f32; 2],
        /// Distance between neighbouring samples (m).
        spacing_m: f32,
        /// Number of samples along y (at least 2).
        rows: usize,
        /// Number of samples along x (at least 2).
        columns: usize,
        /// Heights, row-major, `rows × columns` values (m).
        heights_m: Vec<f32>,
    },
}

impl TerrainCollider {
    /// The flat ground at z = 0.
    pub fn flat_ground() -> Self {
        TerrainCollider::Ground { height_m: 0.0 }
    }

    /// Builds the rapier collider (without material or collision groups).
    pub(crate) fn to_collider_builder(&self, index: usize) -> Result<ColliderBuilder, SimError> {
        let bad = |reason: &str| SimError::InvalidTerrain {
            index,
            reason: reason.to_owned(),
        };
        let finite = |values: &[f32]| values.iter().all(|v| v.is_finite());
        match self {
            TerrainCollider::Ground { height_m } => {
                if !height_m.is_finite() {
                    return Err(bad("ground height is not finite"));
                }
                Ok(
                    ColliderBuilder::halfspace(rapier3d::na::Unit::new_unchecked(Vector::Z))
                        .translation(Vector::new(0.0, 0.0, *height_m)),
                )
            }
            TerrainCollider::Box {
                center_m,
                half_extents_m,
                yaw_rad,
            } => {
                if !finite(center_m) || !finite(&[*yaw_rad]) {
                    return Err(bad("box centre or yaw is not finite"));
                }
                if !half_extents_m.iter().all(|h| *h > 0.0 && h.is_finite()) {
                    return Err(bad("box half extents must be positive"));
                }
                let [hx, hy, hz] = *half_extents_m;
                Ok(
                    ColliderBuilder::cuboid(hx, hy, hz).position(Pose::from_parts(
                        Vector::from_array(*center_m),
                        Rotation::from_rotation_z(*yaw_rad),
                    )),
                )
            }
            TerrainCollider::TiltedBox {
                center_m,
                half_extents_m,
                yaw_rad,
                pitch_rad,
            } => {
                if !finite(center_m) || !finite(&[*yaw_rad, *pitch_rad]) {
                    return Err(bad("tilted box centre, yaw or pitch is not finite"));
                }
                if !half_extents_m.iter().all(|h| *h > 0.0 && h.is_finite()) {
                    return Err(bad("box half extents must be positive"));
                }
                let [hx, hy, hz] = *half_extents_m;
                Ok(
                    ColliderBuilder::cuboid(hx, hy, hz).position(Pose::from_parts(
                        Vector::from_array(*center_m),
                        Rotation::from_rotation_z(*yaw_rad) * Rotation::from_rotation_y(*pitch_rad),
                    )),
                )
            }
            TerrainCollider::TriMesh {
                vertices_m,
                triangles,
            } => {
                if vertices_m.is_empty() || triangles.is_empty() {
                    return Err(bad("triangle mesh without triangles"));
                }
                if !vertices_m.iter().all(|v| finite(v)) {
                    return Err(bad("vertex not finite"));
                }
                let count = vertices_m.len();
                if triangles.iter().flatten().any(|&i| i as usize >= count) {
                    return Err(bad("triangle index out of range"));
                }
                let vertices = vertices_m.iter().map(|v| Vector::from_array(*v)).collect();
                ColliderBuilder::trimesh(vertices, triangles.clone())
                    .map_err(|e| bad(&format!("triangle mesh: {e}")))
            }
            TerrainCollider::HeightField {
                center_m,
                spacing_m,
                rows,
                columns,
                heights_m,
            } => {
                let (rows, columns) = (*rows, *columns);
                if rows < 2 || columns < 2 || heights_m.len() != rows * columns {
                    return Err(bad(
                        "height field needs rows, columns >= 2 and rows × columns heights",
                    ));
                }
                let valid = super::description::is_positive(*spacing_m)
                    && finite(heights_m)
                    && finite(center_m);
                if !valid {
                    return Err(bad("height field spacing must be positive, heights finite"));
                }
                // parry's height field: row i advances local z, column j local x, heights along
                // local y, centred on its origin. Rotating +90° about x maps local y to world z
                // and local z to world −y, so local row i is world row (rows − 1 − i).
                let mut data = vec![0.0; rows * columns];
                for local_row in 0..rows {
                    let world_row = rows - 1 - local_row;
                    for column in 0..columns {
                        // Array2 is column-major.
                        data[column * rows + local_row] = heights_m[world_row * columns + column];
                    }
                }
                let scale = Vector::new(
                    (columns - 1) as f32 * spacing_m,
                    1.0,
                    (rows - 1) as f32 * spacing_m,
                );
                Ok(
                    ColliderBuilder::heightfield(Array2::new(rows, columns, data), scale).position(
                        Pose::from_parts(
                            Vector::new(center_m[0], center_m[1], 0.0),
                            Rotation::from_rotation_x(std::f32::consts::FRAC_PI_2),
                        ),
                    ),
                )
            }
        }
    }
}
