//! The robot description: links, joints, inertias and collision shapes of a quadruped, read
//! from the project's own TOML file (`common/robots/go2.toml`) or built from a URDF
//! ([`crate::sim::urdf`]).
//!
//! The shape of the description is that of a 12-joint quadruped: a base link and four legs in
//! Unitree order (FR, FL, RR, RL), each a chain hip → thigh → calf of revolute joints with a
//! foot sphere on the calf. Link frames are joint frames (URDF convention), SI units, z up.

use super::SimError;
use common::layout::{NUM_JOINTS, NUM_LEGS};
use rapier3d::math::{Pose, Rotation, Vector};
use serde::{Deserialize, Serialize};

/// The Go2 description shipped with the project (`common/robots/go2.toml`, shared with deploy
/// through [`common::robot`]), embedded so a worker needs no files.
pub use common::robot::GO2_DESCRIPTION_TOML;

/// What a collider's contacts count as (SPEC §3 collision states, eq. 8 leg contacts, eq. 9).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BodyPart {
    /// The trunk box ("base" in the collision states).
    Trunk,
    /// The head.
    Head,
    /// A hip (abduction) link.
    Hip,
    /// A thigh.
    Thigh,
    /// A calf (shank), without its foot.
    Calf,
    /// A foot sphere.
    Foot,
}

/// A primitive collision shape in its collider frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ShapeDescription {
    /// A box with the given half extents along the collider axes (m).
    Box {
        /// Half extents x, y, z (m).
        half_extents_m: [f32; 3],
    },
    /// A sphere (m).
    Sphere {
        /// Radius (m).
        radius_m: f32,
    },
    /// A cylinder along the collider's z axis (URDF convention).
    Cylinder {
        /// Radius (m).
        radius_m: f32,
        /// Half of the length along z (m).
        half_length_m: f32,
    },
    /// A capsule: all points within `radius_m` of the segment `a_m`–`b_m` (collider frame).
    Capsule {
        /// First segment end (m).
        a_m: [f32; 3],
        /// Second segment end (m).
        b_m: [f32; 3],
        /// Radius (m).
        radius_m: f32,
    },
}

/// One collider attached to a link.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColliderDescription {
    /// What its contacts count as.
    pub part: BodyPart,
    /// Collider frame origin in the link frame (m).
    pub position_m: [f32; 3],
    /// Collider frame orientation in the link frame: fixed-axis roll, pitch, yaw (rad, URDF).
    pub rpy_rad: [f32; 3],
    /// The shape.
    pub shape: ShapeDescription,
}

/// Mass properties and colliders of one rigid link.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkDescription {
    /// Link name (URDF link name).
    pub name: String,
    /// Mass (kg).
    pub mass_kg: f32,
    /// Centre of mass in the link frame (m).
    pub com_m: [f32; 3],
    /// Inertia about the centre of mass in link axes: [Ixx, Iyy, Izz, Ixy, Ixz, Iyz] (kg·m²).
    pub inertia_kg_m2: [f32; 6],
    /// Collision shapes.
    #[serde(default)]
    pub colliders: Vec<ColliderDescription>,
}

/// A revolute joint and the link it moves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointDescription {
    /// Joint name (URDF joint name, e.g. `FR_hip_joint`).
    pub name: String,
    /// Joint frame origin in the parent link frame (m).
    pub origin_m: [f32; 3],
    /// Joint frame orientation in the parent link frame, fixed-axis roll-pitch-yaw (rad).
    pub origin_rpy_rad: [f32; 3],
    /// Rotation axis in the joint (= child link) frame, unit length.
    pub axis: [f32; 3],
    /// Position range [lower, upper] (rad).
    pub range_rad: [f32; 2],
    /// Default position: the origin of the policy's action offsets (eq. 2) (rad).
    pub default_position_rad: f32,
    /// Motor torque limit, symmetric (N·m).
    pub torque_limit_n_m: f32,
    /// Motor velocity limit (rad/s), from the URDF; recorded, not enforced by the simulator.
    pub velocity_limit_rad_s: f32,
    /// Viscous joint damping (N·m·s/rad), on top of the PD loop's Kd.
    pub damping_n_m_s_per_rad: f32,
    /// Dry (Coulomb) joint friction, the largest torque friction may produce (N·m).
    pub friction_n_m: f32,
    /// Reflected rotor inertia added to the joint's diagonal (kg·m²).
    pub armature_kg_m2: f32,
    /// The child link.
    pub link: LinkDescription,
}

/// One leg: hip (abduction), thigh (hip pitch) and calf (knee) joints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LegDescription {
    /// Leg name (FR, FL, RR, RL).
    pub name: String,
    /// Hip (abduction) joint, child of the base.
    pub hip: JointDescription,
    /// Thigh (hip pitch) joint, child of the hip link.
    pub thigh: JointDescription,
    /// Calf (knee) joint, child of the thigh link; its link carries the foot sphere.
    pub calf: JointDescription,
}

impl LegDescription {
    /// The three joints hip, thigh, calf.
    pub fn joints(&self) -> [&JointDescription; 3] {
        [&self.hip, &self.thigh, &self.calf]
    }

    /// The foot sphere: centre in the calf frame (m) and radius (m), or `None` when the calf
    /// has no collider of part `foot` that is a sphere.
    pub fn foot_sphere(&self) -> Option<([f32; 3], f32)> {
        self.calf
            .link
            .colliders
            .iter()
            .find_map(|collider| match collider.shape {
                ShapeDescription::Sphere { radius_m } if collider.part == BodyPart::Foot => {
                    Some((collider.position_m, radius_m))
                }
                _ => None,
            })
    }
}

/// A reference pose of the whole robot (the menagerie's `home` keyframe for the Go2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HomePose {
    /// Base height above flat ground (m).
    pub base_height_m: f32,
    /// Joint positions, Unitree order (rad).
    pub joint_pos_rad: [f32; NUM_JOINTS],
}

/// A quadruped: base link and four legs in Unitree order (FR, FL, RR, RL).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotDescription {
    /// Robot name.
    pub name: String,
    /// A reference pose (keyframe) the description's source ships.
    pub home_pose: HomePose,
    /// The base (trunk) link, with trunk and head colliders.
    pub base: LinkDescription,
    /// The legs, Unitree order.
    pub legs: Vec<LegDescription>,
}

impl RobotDescription {
    /// The embedded Go2 (`common/robots/go2.toml`).
    ///
    /// # Panics
    /// Never: the embedded file is parsed and validated by a unit test.
    pub fn go2() -> Self {
        Self::from_toml_str(GO2_DESCRIPTION_TOML, "embedded go2.toml")
            .expect("the embedded go2.toml is valid (checked by a unit test)")
    }

    /// Parses and validates a TOML description; `origin` names the text in errors.
    ///
    /// # Errors
    /// [`SimError::InvalidToml`] (unknown key, wrong type) or [`SimError::InvalidDescription`].
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, SimError> {
        let description: Self = toml::from_str(text).map_err(|e| SimError::InvalidToml {
            origin: if origin.is_empty() {
                String::new()
            } else {
                format!(" in {origin}")
            },
            message: e.to_string(),
        })?;
        description.validate()?;
        Ok(description)
    }

    /// The 12 joints in Unitree order (FR, FL, RR, RL × hip, thigh, calf).
    pub fn joints(&self) -> impl Iterator<Item = &JointDescription> {
        self.legs.iter().flat_map(|leg| leg.joints())
    }

    /// Default joint positions (eq. 2's offset origin), Unitree order (rad).
    pub fn default_joint_pos_rad(&self) -> [f32; NUM_JOINTS] {
        self.joint_array(|joint| joint.default_position_rad)
    }

    /// Torque limits, Unitree order (N·m).
    pub fn torque_limits_n_m(&self) -> [f32; NUM_JOINTS] {
        self.joint_array(|joint| joint.torque_limit_n_m)
    }

    /// Joint position ranges [lower, upper], Unitree order (rad).
    pub fn joint_ranges_rad(&self) -> [[f32; 2]; NUM_JOINTS] {
        self.joint_array(|joint| joint.range_rad)
    }

    /// Foot sphere centres in their calf frames (m), legs in Unitree order.
    pub fn foot_positions_in_calf_m(&self) -> [[f32; 3]; NUM_LEGS] {
        std::array::from_fn(|leg| self.legs[leg].foot_sphere().map_or([0.0; 3], |(c, _)| c))
    }

    /// Foot sphere radii (m), legs in Unitree order.
    pub fn foot_radii_m(&self) -> [f32; NUM_LEGS] {
        std::array::from_fn(|leg| self.legs[leg].foot_sphere().map_or(0.0, |(_, r)| r))
    }

    /// Base height at which the lowest foot sphere touches z = 0 with the base level and the
    /// joints at `joint_pos_rad` (m): the height to spawn a robot standing on flat ground.
    pub fn standing_height_m(&self, joint_pos_rad: &[f32; NUM_JOINTS]) -> f32 {
        let mut lowest = f32::INFINITY;
        for (leg_index, leg) in self.legs.iter().enumerate() {
            let mut pose = Pose::IDENTITY;
            for (joint_index, joint) in leg.joints().into_iter().enumerate() {
                let origin = Pose::from_parts(
                    Vector::from_array(joint.origin_m),
                    rotation_from_rpy(joint.origin_rpy_rad),
                );
                let angle = joint_pos_rad[leg_index * 3 + joint_index];
                let rotation = Rotation::from_axis_angle(Vector::from_array(joint.axis), angle);
                pose = pose * origin * Pose::from_rotation(rotation);
            }
            if let Some((centre, radius)) = leg.foot_sphere() {
                let foot = pose.transform_point(Vector::from_array(centre));
                lowest = lowest.min(foot.z - radius);
            }
        }
        if lowest.is_finite() {
            -lowest
        } else {
            0.0
        }
    }

    /// Total mass of all links (kg).
    pub fn total_mass_kg(&self) -> f32 {
        self.base.mass_kg + self.joints().map(|joint| joint.link.mass_kg).sum::<f32>()
    }

    fn joint_array<T: Copy + Default>(
        &self,
        field: impl Fn(&JointDescription) -> T,
    ) -> [T; NUM_JOINTS] {
        let mut out = [T::default(); NUM_JOINTS];
        for (slot, joint) in out.iter_mut().zip(self.joints()) {
            *slot = field(joint);
        }
        out
    }

    /// Checks what the types cannot: four legs, finite positive masses and inertias, ordered
    /// ranges holding the default pose, positive limits, unit axes, one foot sphere per calf.
    ///
    /// # Errors
    /// [`SimError::InvalidDescription`] naming the first offending item.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |what: String| Err(SimError::InvalidDescription(what));
        if self.legs.len() != NUM_LEGS {
            return bad(format!(
                "{} legs, a quadruped has {NUM_LEGS}",
                self.legs.len()
            ));
        }
        validate_link(&self.base)?;
        // Unitree order by geometry: front legs ahead of the base origin, right legs at −y.
        for (index, (leg, (front, right))) in self
            .legs
            .iter()
            .zip([(true, true), (true, false), (false, true), (false, false)])
            .enumerate()
        {
            let [x, y, _] = leg.hip.origin_m;
            if (x > 0.0) != front || (y < 0.0) != right {
                return bad(format!(
                    "leg {index} ({}): hip at x {x}, y {y} is not {} {} (legs go FR, FL, RR, RL)",
                    leg.name,
                    if front { "front" } else { "rear" },
                    if right { "right" } else { "left" },
                ));
            }
        }
        for leg in &self.legs {
            for joint in leg.joints() {
                validate_link(&joint.link)?;
                let name = &joint.name;
                let [lower, upper] = joint.range_rad;
                if lower.is_nan() || upper.is_nan() || lower >= upper {
                    return bad(format!("joint {name}: range lower bound not below upper"));
                }
                if !(lower..=upper).contains(&joint.default_position_rad) {
                    return bad(format!("joint {name}: default position outside its range"));
                }
                if !is_positive(joint.torque_limit_n_m) || !is_positive(joint.velocity_limit_rad_s)
                {
                    return bad(format!(
                        "joint {name}: torque and velocity limits must be > 0"
                    ));
                }
                let norm = joint.axis.iter().map(|a| a * a).sum::<f32>().sqrt();
                if (norm - 1.0).abs() > 1e-3 {
                    return bad(format!("joint {name}: axis is not a unit vector"));
                }
                let dynamics = [
                    joint.damping_n_m_s_per_rad,
                    joint.friction_n_m,
                    joint.armature_kg_m2,
                ];
                if dynamics.iter().any(|v| !v.is_finite() || *v < 0.0) {
                    return bad(format!(
                        "joint {name}: damping, friction, armature must be >= 0"
                    ));
                }
                if !all_finite(&joint.origin_m) || !all_finite(&joint.origin_rpy_rad) {
                    return bad(format!("joint {name}: origin is not finite"));
                }
            }
            if leg.foot_sphere().is_none() {
                return bad(format!(
                    "leg {}: the calf has no `foot` sphere collider",
                    leg.name
                ));
            }
        }
        let home = &self.home_pose;
        if !home.base_height_m.is_finite() || !all_finite(&home.joint_pos_rad) {
            return bad("home_pose: not finite".to_owned());
        }
        Ok(())
    }
}

/// Fixed-axis roll-pitch-yaw (URDF) as a rotation: Rz(yaw)·Ry(pitch)·Rx(roll).
pub(crate) fn rotation_from_rpy(rpy: [f32; 3]) -> Rotation {
    Rotation::from_euler(rapier3d::glamx::EulerRot::ZYX, rpy[2], rpy[1], rpy[0])
}

/// Finite and strictly positive (false for NaN).
pub(crate) fn is_positive(value: f32) -> bool {
    value.is_finite() && value > 0.0
}

fn all_finite(values: &[f32]) -> bool {
    values.iter().all(|v| v.is_finite())
}

fn validate_link(link: &LinkDescription) -> Result<(), SimError> {
    let bad = |what: &str| {
        Err(SimError::InvalidDescription(format!(
            "link {}: {what}",
            link.name
        )))
    };
    if !is_positive(link.mass_kg) {
        return bad("mass must be positive");
    }
    if !all_finite(&link.com_m) || !all_finite(&link.inertia_kg_m2) {
        return bad("centre of mass or inertia not finite");
    }
    let [ixx, iyy, izz, ..] = link.inertia_kg_m2;
    if ![ixx, iyy, izz].into_iter().all(is_positive) {
        return bad("inertia diagonal must be positive");
    }
    for collider in &link.colliders {
        let positive = |v: f32| v > 0.0 && v.is_finite();
        let ok = match collider.shape {
            ShapeDescription::Box { half_extents_m } => half_extents_m.iter().all(|v| positive(*v)),
            ShapeDescription::Sphere { radius_m } => positive(radius_m),
            ShapeDescription::Cylinder {
                radius_m,
                half_length_m,
            } => positive(radius_m) && positive(half_length_m),
            ShapeDescription::Capsule { a_m, b_m, radius_m } => {
                positive(radius_m) && all_finite(&a_m) && all_finite(&b_m)
            }
        };
        if !ok || !all_finite(&collider.position_m) || !all_finite(&collider.rpy_rad) {
            return bad("collider sizes must be positive and finite");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deploy reads the joint contract from the same file through `common::robot`: it must
    /// be what the simulator's full description says.
    #[test]
    fn commons_joint_contract_is_the_descriptions() {
        let description = RobotDescription::go2();
        let contract = common::robot::JointContract::go2();
        assert_eq!(
            contract.default_joint_pos_rad,
            description.default_joint_pos_rad()
        );
        assert_eq!(contract.joint_ranges_rad, description.joint_ranges_rad());
        assert_eq!(contract.torque_limits_n_m, description.torque_limits_n_m());
        let velocity: Vec<f32> = description
            .joints()
            .map(|j| j.velocity_limit_rad_s)
            .collect();
        assert_eq!(contract.velocity_limits_rad_s.to_vec(), velocity);
    }
    use common::layout::JOINT_NAMES;

    #[test]
    fn embedded_go2_parses_and_validates() {
        let go2 = RobotDescription::go2();
        assert_eq!(go2.legs.len(), 4);
        let names: Vec<&str> = go2.joints().map(|j| j.name.as_str()).collect();
        let expected: Vec<String> = JOINT_NAMES.iter().map(|n| format!("{n}_joint")).collect();
        assert_eq!(names, expected, "joints in Unitree order");
        // Menagerie Go2: 6.921 + 4 × (0.678 + 1.152 + 0.241352) kg.
        assert!(
            (go2.total_mass_kg() - 15.206408).abs() < 1e-4,
            "{}",
            go2.total_mass_kg()
        );
    }

    #[test]
    fn default_pose_is_the_legged_gym_go2_pose() {
        let go2 = RobotDescription::go2();
        // legged_gym / unitree_rl_gym GO2RoughCfg.init_state.default_joint_angles.
        let expected = [
            -0.1, 0.8, -1.5, 0.1, 0.8, -1.5, -0.1, 1.0, -1.5, 0.1, 1.0, -1.5,
        ];
        assert_eq!(go2.default_joint_pos_rad(), expected);
        let limits = go2.torque_limits_n_m();
        for (i, limit) in limits.iter().enumerate() {
            let expected = if i % 3 == 2 { 45.43 } else { 23.7 };
            assert_eq!(*limit, expected, "joint {}", JOINT_NAMES[i]);
        }
    }

    #[test]
    fn misspelt_key_is_refused_with_its_name() {
        let text = GO2_DESCRIPTION_TOML.replacen("mass_kg = 6.921", "mass_kgs = 6.921", 1);
        let err = RobotDescription::from_toml_str(&text, "test").expect_err("unknown key");
        assert!(err.to_string().contains("mass_kgs"), "{err}");
    }

    #[test]
    fn default_outside_range_is_refused() {
        let text = GO2_DESCRIPTION_TOML.replacen(
            "default_position_rad = -1.5",
            "default_position_rad = -3.0",
            1,
        );
        let err = RobotDescription::from_toml_str(&text, "").expect_err("out of range");
        assert!(err.to_string().contains("FR_calf_joint"), "{err}");
    }

    #[test]
    fn legs_out_of_unitree_order_are_refused() {
        let mut go2 = RobotDescription::go2();
        go2.legs.swap(0, 1);
        let err = go2.validate().expect_err("FL listed first");
        assert!(err.to_string().contains("FR, FL, RR, RL"), "{err}");
    }

    #[test]
    fn missing_file_names_the_path() {
        let err = RobotDescription::load(std::path::Path::new("/nonexistent/robot.toml"))
            .expect_err("io");
        assert!(err.to_string().contains("/nonexistent/robot.toml"), "{err}");
    }
}
