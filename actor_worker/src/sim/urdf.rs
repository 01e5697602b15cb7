//! A URDF loader: builds a [`RobotDescription`] from a quadruped's URDF so users can bring
//! their own robot.
//!
//! The URDF tree is mapped onto the description's shape (base + 4 legs × hip, thigh, calf) by
//! joint names ([`UrdfMapping`]; the default is Unitree's `FR_hip_joint` … `RL_calf_joint`).
//! Links attached by fixed joints (rotors, head, sensors, feet) are merged into the actuated
//! link above them: masses add, centres of mass average, inertias combine with the
//! parallel-axis theorem, colliders move into the merged link's frame. Collision geometry must
//! be primitive (box, cylinder, sphere); the foot must be a sphere.

use super::description::rotation_from_rpy;
use super::description::{
    BodyPart, ColliderDescription, HomePose, JointDescription, LegDescription, LinkDescription,
    RobotDescription, ShapeDescription,
};
use super::SimError;
use common::layout::{NUM_JOINTS, NUM_LEGS};
use rapier3d::glamx::EulerRot;
use rapier3d::math::{Matrix, Pose, Vector};
use std::collections::HashMap;

/// How a URDF's joints and links map onto the quadruped description.
#[derive(Debug, Clone, PartialEq)]
pub struct UrdfMapping {
    /// Name of the base (trunk) link. Default `base`.
    pub base_link: String,
    /// Leg name prefixes in Unitree order (front-right, front-left, rear-right, rear-left).
    /// Default `FR`, `FL`, `RR`, `RL`.
    pub leg_prefixes: [String; NUM_LEGS],
    /// Joint name suffixes of hip, thigh and calf: joint name = prefix + suffix. Default
    /// `_hip_joint`, `_thigh_joint`, `_calf_joint`.
    pub joint_suffixes: [String; 3],
    /// Foot link name suffix: foot link = prefix + suffix; its collider is the foot sphere.
    /// Default `_foot`.
    pub foot_link_suffix: String,
    /// Colliders of base-subtree links whose name contains this (case-insensitive) count as
    /// the head. Default `head`.
    pub head_link_keyword: String,
    /// Default joint pose (eq. 2 offsets), Unitree order; URDF has none. Default: the
    /// legged_gym Go2 pose.
    pub default_joint_pos_rad: [f32; NUM_JOINTS],
    /// Skip mesh colliders instead of refusing the file. Default false.
    pub skip_mesh_colliders: bool,
}

impl Default for UrdfMapping {
    fn default() -> Self {
        Self {
            base_link: "base".to_owned(),
            leg_prefixes: ["FR", "FL", "RR", "RL"].map(str::to_owned),
            joint_suffixes: ["_hip_joint", "_thigh_joint", "_calf_joint"].map(str::to_owned),
            foot_link_suffix: "_foot".to_owned(),
            head_link_keyword: "head".to_owned(),
            default_joint_pos_rad: [
                -0.1, 0.8, -1.5, 0.1, 0.8, -1.5, -0.1, 1.0, -1.5, 0.1, 1.0, -1.5,
            ],
            skip_mesh_colliders: false,
        }
    }
}

/// A URDF link as read.
#[derive(Debug, Clone, Default)]
struct UrdfLink {
    mass_kg: f32,
    /// Inertial frame in the link frame.
    inertial_origin: Pose,
    /// Inertia tensor in the inertial frame.
    inertia: Matrix,
    /// Collision geometry: frame in the link frame, shape.
    collisions: Vec<(Pose, ShapeDescription)>,
}

/// A URDF joint as read.
#[derive(Debug, Clone)]
struct UrdfJoint {
    name: String,
    kind: String,
    parent: String,
    child: String,
    origin_xyz: [f32; 3],
    origin_rpy: [f32; 3],
    axis: [f32; 3],
    limit: Option<[f32; 4]>,
    damping: f32,
    friction: f32,
}

/// Builds a quadruped description from URDF text.
///
/// # Errors
/// [`SimError::InvalidXml`] for malformed XML, [`SimError::Urdf`] naming the element that
/// does not fit (missing joint, non-revolute leg joint, mesh collider, missing foot sphere),
/// [`SimError::InvalidDescription`] when the result does not validate.
pub fn description_from_urdf(
    text: &str,
    mapping: &UrdfMapping,
) -> Result<RobotDescription, SimError> {
    let document =
        roxmltree::Document::parse(text).map_err(|e| SimError::InvalidXml(e.to_string()))?;
    let robot = document.root_element();
    if robot.tag_name().name() != "robot" {
        return Err(SimError::Urdf("the root element is not <robot>".to_owned()));
    }
    let name = robot.attribute("name").unwrap_or("urdf_robot").to_owned();

    let mut links = HashMap::new();
    let mut joints = Vec::new();
    for node in robot.children().filter(roxmltree::Node::is_element) {
        match node.tag_name().name() {
            "link" => {
                let link_name = required_attribute(&node, "name")?;
                links.insert(link_name.to_owned(), read_link(&node, link_name, mapping)?);
            }
            "joint" => joints.push(read_joint(&node)?),
            _ => {}
        }
    }
    let joint_by_name: HashMap<&str, &UrdfJoint> =
        joints.iter().map(|j| (j.name.as_str(), j)).collect();
    let fixed_children = |parent: &str| -> Vec<&UrdfJoint> {
        joints
            .iter()
            .filter(|j| j.kind == "fixed" && j.parent == parent)
            .collect()
    };

    // Collects a link and its fixed-joint subtree, with each link's pose in the root's frame.
    let collect_subtree = |root: &str| -> Vec<(String, Pose)> {
        let mut out = vec![(root.to_owned(), Pose::IDENTITY)];
        let mut index = 0;
        while index < out.len() {
            let (parent, parent_pose) = out[index].clone();
            for joint in fixed_children(&parent) {
                let origin = Pose::from_parts(
                    Vector::from_array(joint.origin_xyz),
                    rotation_from_rpy(joint.origin_rpy),
                );
                out.push((joint.child.clone(), parent_pose * origin));
            }
            index += 1;
        }
        out
    };

    let merge = |root: &str,
                 part_of: &dyn Fn(&str) -> BodyPart|
     -> Result<LinkDescription, SimError> {
        let mut mass = 0.0_f32;
        let mut weighted_com = Vector::ZERO;
        let subtree = collect_subtree(root);
        let mut colliders = Vec::new();
        let mut pieces = Vec::new();
        for (link_name, pose) in &subtree {
            let link = links.get(link_name).ok_or_else(|| {
                SimError::Urdf(format!("joint refers to unknown link `{link_name}`"))
            })?;
            let inertial = *pose * link.inertial_origin;
            mass += link.mass_kg;
            weighted_com += inertial.translation * link.mass_kg;
            pieces.push((link.mass_kg, inertial, link.inertia));
            for (frame, shape) in &link.collisions {
                let collider_pose = *pose * *frame;
                let (yaw, pitch, roll) = collider_pose.rotation.to_euler(EulerRot::ZYX);
                colliders.push(ColliderDescription {
                    part: part_of(link_name),
                    position_m: collider_pose.translation.to_array(),
                    rpy_rad: [roll, pitch, yaw],
                    shape: *shape,
                });
            }
        }
        if !super::description::is_positive(mass) {
            return Err(SimError::Urdf(format!(
                "link `{root}` and its fixed children have no mass"
            )));
        }
        let com = weighted_com / mass;
        let mut inertia = Matrix::ZERO;
        for (piece_mass, frame, piece_inertia) in pieces {
            let rotation = Matrix::from_quat(frame.rotation);
            let offset = frame.translation - com;
            let parallel_axis =
                (Matrix::IDENTITY * offset.length_squared() - outer(offset, offset)) * piece_mass;
            inertia += rotation * piece_inertia * rotation.transpose() + parallel_axis;
        }
        Ok(LinkDescription {
            name: root.to_owned(),
            mass_kg: mass,
            com_m: com.to_array(),
            inertia_kg_m2: [
                inertia.x_axis.x,
                inertia.y_axis.y,
                inertia.z_axis.z,
                inertia.y_axis.x,
                inertia.z_axis.x,
                inertia.z_axis.y,
            ],
            colliders,
        })
    };

    let keyword = mapping.head_link_keyword.to_lowercase();
    let base_part = |link: &str| {
        if !keyword.is_empty() && link.to_lowercase().contains(&keyword) {
            BodyPart::Head
        } else {
            BodyPart::Trunk
        }
    };
    let base = merge(&mapping.base_link, &base_part)?;

    let mut legs = Vec::with_capacity(NUM_LEGS);
    for (leg_index, prefix) in mapping.leg_prefixes.iter().enumerate() {
        let foot_link = format!("{prefix}{}", mapping.foot_link_suffix);
        let mut expected_parent = mapping.base_link.clone();
        let mut leg_joints = Vec::with_capacity(3);
        for (joint_index, suffix) in mapping.joint_suffixes.iter().enumerate() {
            let joint_name = format!("{prefix}{suffix}");
            let joint = joint_by_name
                .get(joint_name.as_str())
                .ok_or_else(|| SimError::Urdf(format!("no joint `{joint_name}`")))?;
            if joint.kind != "revolute" {
                return Err(SimError::Urdf(format!(
                    "joint `{joint_name}` is `{}`, a leg joint must be revolute with limits",
                    joint.kind
                )));
            }
            // The parent must be the previous actuated link or one of its fixed children.
            let parent_subtree = collect_subtree(&expected_parent);
            let Some((_, parent_offset)) = parent_subtree.iter().find(|(n, _)| *n == joint.parent)
            else {
                return Err(SimError::Urdf(format!(
                    "joint `{joint_name}` hangs from `{}`, expected `{expected_parent}`",
                    joint.parent
                )));
            };
            let origin = *parent_offset
                * Pose::from_parts(
                    Vector::from_array(joint.origin_xyz),
                    rotation_from_rpy(joint.origin_rpy),
                );
            let [lower, upper, effort, velocity] = joint
                .limit
                .ok_or_else(|| SimError::Urdf(format!("joint `{joint_name}` has no <limit>")))?;
            let part = [BodyPart::Hip, BodyPart::Thigh, BodyPart::Calf][joint_index];
            let foot = foot_link.clone();
            let part_of = move |link: &str| if link == foot { BodyPart::Foot } else { part };
            let link = merge(&joint.child, &part_of)?;
            let (yaw, pitch, roll) = origin.rotation.to_euler(EulerRot::ZYX);
            let axis = Vector::from_array(joint.axis).normalize_or_zero();
            leg_joints.push(JointDescription {
                name: joint_name,
                origin_m: origin.translation.to_array(),
                origin_rpy_rad: [roll, pitch, yaw],
                axis: axis.to_array(),
                range_rad: [lower, upper],
                default_position_rad: mapping.default_joint_pos_rad[leg_index * 3 + joint_index],
                torque_limit_n_m: effort,
                velocity_limit_rad_s: velocity,
                damping_n_m_s_per_rad: joint.damping,
                friction_n_m: joint.friction,
                armature_kg_m2: 0.0,
                link,
            });
            expected_parent = joint.child.clone();
        }
        let [hip, thigh, calf]: [JointDescription; 3] = leg_joints
            .try_into()
            .map_err(|_| SimError::Urdf(format!("leg {prefix}: expected three joints")))?;
        legs.push(LegDescription {
            name: prefix.clone(),
            hip,
            thigh,
            calf,
        });
    }

    let default_pose = mapping.default_joint_pos_rad;
    let mut description = RobotDescription {
        name,
        home_pose: HomePose {
            base_height_m: 0.0,
            joint_pos_rad: default_pose,
        },
        base,
        legs,
    };
    description.home_pose.base_height_m = description.standing_height_m(&default_pose);
    description.validate()?;
    Ok(description)
}

fn outer(a: Vector, b: Vector) -> Matrix {
    Matrix::from_cols(a * b.x, a * b.y, a * b.z)
}

fn required_attribute<'a>(node: &roxmltree::Node<'a, '_>, name: &str) -> Result<&'a str, SimError> {
    node.attribute(name).ok_or_else(|| {
        SimError::Urdf(format!(
            "<{}> without `{name}` attribute",
            node.tag_name().name()
        ))
    })
}

fn child<'a, 'input>(
    node: &roxmltree::Node<'a, 'input>,
    tag: &str,
) -> Option<roxmltree::Node<'a, 'input>> {
    node.children()
        .find(|c| c.is_element() && c.tag_name().name() == tag)
}

fn parse_floats<const N: usize>(text: &str, what: &str) -> Result<[f32; N], SimError> {
    let values: Vec<f32> = text
        .split_whitespace()
        .map(str::parse::<f32>)
        .collect::<Result<_, _>>()
        .map_err(|e| SimError::Urdf(format!("{what}: `{text}`: {e}")))?;
    values
        .try_into()
        .map_err(|_| SimError::Urdf(format!("{what}: expected {N} numbers, got `{text}`")))
}

fn float_attribute(
    node: &roxmltree::Node,
    name: &str,
    default: Option<f32>,
) -> Result<f32, SimError> {
    match node.attribute(name) {
        Some(text) => text.trim().parse::<f32>().map_err(|e| {
            SimError::Urdf(format!("<{}> {name}=`{text}`: {e}", node.tag_name().name()))
        }),
        None => default.ok_or_else(|| {
            SimError::Urdf(format!(
                "<{}> without `{name}` attribute",
                node.tag_name().name()
            ))
        }),
    }
}

/// `<origin xyz rpy>` of a node (identity when absent).
fn read_origin(node: &roxmltree::Node) -> Result<([f32; 3], [f32; 3]), SimError> {
    let Some(origin) = child(node, "origin") else {
        return Ok(([0.0; 3], [0.0; 3]));
    };
    let xyz = origin
        .attribute("xyz")
        .map_or(Ok([0.0; 3]), |t| parse_floats(t, "origin xyz"))?;
    let rpy = origin
        .attribute("rpy")
        .map_or(Ok([0.0; 3]), |t| parse_floats(t, "origin rpy"))?;
    Ok((xyz, rpy))
}

fn read_link(
    node: &roxmltree::Node,
    link_name: &str,
    mapping: &UrdfMapping,
) -> Result<UrdfLink, SimError> {
    let mut link = UrdfLink::default();
    if let Some(inertial) = child(node, "inertial") {
        let (xyz, rpy) = read_origin(&inertial)?;
        link.inertial_origin = Pose::from_parts(Vector::from_array(xyz), rotation_from_rpy(rpy));
        if let Some(mass) = child(&inertial, "mass") {
            link.mass_kg = float_attribute(&mass, "value", None)?;
        }
        if let Some(i) = child(&inertial, "inertia") {
            let get = |name: &str| float_attribute(&i, name, Some(0.0));
            let (ixx, iyy, izz) = (get("ixx")?, get("iyy")?, get("izz")?);
            let (ixy, ixz, iyz) = (get("ixy")?, get("ixz")?, get("iyz")?);
            link.inertia = Matrix::from_cols(
                Vector::new(ixx, ixy, ixz),
                Vector::new(ixy, iyy, iyz),
                Vector::new(ixz, iyz, izz),
            );
        }
    }
    for collision in node
        .children()
        .filter(|c| c.is_element() && c.tag_name().name() == "collision")
    {
        let (xyz, rpy) = read_origin(&collision)?;
        let frame = Pose::from_parts(Vector::from_array(xyz), rotation_from_rpy(rpy));
        let geometry = child(&collision, "geometry")
            .and_then(|g| g.children().find(roxmltree::Node::is_element))
            .ok_or_else(|| {
                SimError::Urdf(format!("link `{link_name}`: <collision> without geometry"))
            })?;
        let shape = match geometry.tag_name().name() {
            "box" => {
                let size: [f32; 3] = parse_floats(required_attribute(&geometry, "size")?, "box size")?;
                ShapeDescription::Box { half_extents_m: size.map(|s| s * 0.5) }
            }
            "cylinder" => ShapeDescription::Cylinder {
                radius_m: float_attribute(&geometry, "radius", None)?,
                half_length_m: float_attribute(&geometry, "length", None)? * 0.5,
            },
            "sphere" => ShapeDescription::Sphere { radius_m: float_attribute(&geometry, "radius", None)? },
            "mesh" if mapping.skip_mesh_colliders => continue,
            other => {
                return Err(SimError::Urdf(format!(
                    "link `{link_name}`: <{other}> collision geometry is not supported (box, cylinder, sphere)"
                )))
            }
        };
        link.collisions.push((frame, shape));
    }
    Ok(link)
}

fn read_joint(node: &roxmltree::Node) -> Result<UrdfJoint, SimError> {
    let name = required_attribute(node, "name")?.to_owned();
    let kind = required_attribute(node, "type")?.to_owned();
    let link_of = |tag: &str| -> Result<String, SimError> {
        let element = child(node, tag)
            .ok_or_else(|| SimError::Urdf(format!("joint `{name}` without <{tag}>")))?;
        Ok(required_attribute(&element, "link")?.to_owned())
    };
    let parent = link_of("parent")?;
    let child_link = link_of("child")?;
    let (origin_xyz, origin_rpy) = read_origin(node)?;
    let axis = match child(node, "axis").and_then(|a| a.attribute("xyz")) {
        Some(text) => parse_floats(text, "axis xyz")?,
        None => [1.0, 0.0, 0.0],
    };
    let limit = match child(node, "limit") {
        Some(limit) => Some([
            float_attribute(&limit, "lower", Some(0.0))?,
            float_attribute(&limit, "upper", Some(0.0))?,
            float_attribute(&limit, "effort", None)?,
            float_attribute(&limit, "velocity", None)?,
        ]),
        None => None,
    };
    let (damping, friction) = match child(node, "dynamics") {
        Some(dynamics) => (
            float_attribute(&dynamics, "damping", Some(0.0))?,
            float_attribute(&dynamics, "friction", Some(0.0))?,
        ),
        None => (0.0, 0.0),
    };
    Ok(UrdfJoint {
        name,
        kind,
        parent,
        child: child_link,
        origin_xyz,
        origin_rpy,
        axis,
        limit,
        damping,
        friction,
    })
}
