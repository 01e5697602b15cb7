//! Cross-checks of the project's Go2 description against the reference descriptions in
//! `../shared/reference/` (MuJoCo Menagerie MJCF, Unitree URDF), when that folder exists.

use super::description::RobotDescription;
use super::urdf::{description_from_urdf, UrdfMapping};
use super::world::{Go2World, GRAVITY_M_S2};
use super::TerrainCollider;
use common::config::SimConfig;
use common::layout::{NUM_JOINTS, POLICY_DT_S};
use rapier3d::math::{Matrix, Rotation, Vector};
use std::collections::HashMap;
use std::path::PathBuf;

fn reference_dir() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/reference"
    ))
}

/// The reference file's text, or `None` (after printing why) when the folder is absent.
fn read_reference(relative: &str) -> Option<String> {
    let path = reference_dir().join(relative);
    match std::fs::read_to_string(&path) {
        Ok(text) => Some(text),
        Err(_) => {
            println!(
                "skipped: reference folder absent ({} not readable)",
                path.display()
            );
            None
        }
    }
}

fn floats(text: &str) -> Vec<f32> {
    text.split_whitespace()
        .map(|v| v.parse::<f32>().expect("number in reference file"))
        .collect()
}

/// One MJCF body as far as the checks need it.
#[derive(Debug, Default)]
struct MjcfBody {
    pos: [f32; 3],
    mass: f32,
    com: [f32; 3],
    /// Inertia tensor in the body frame (from `diaginertia` rotated by `quat`).
    inertia: Matrix,
    joint: Option<(String, String)>,
}

struct Mjcf {
    bodies: HashMap<String, MjcfBody>,
    joint_order: Vec<String>,
    /// Joint class → (range, axis) from the defaults.
    class_range: HashMap<String, [f32; 2]>,
    class_axis: HashMap<String, [f32; 3]>,
    class_ctrl: HashMap<String, f32>,
    foot_pos: [f32; 3],
    foot_radius: f32,
    home_qpos: Vec<f32>,
}

fn parse_mjcf(text: &str) -> Mjcf {
    let document = roxmltree::Document::parse(text).expect("MJCF is XML");
    let mut mjcf = Mjcf {
        bodies: HashMap::new(),
        joint_order: Vec::new(),
        class_range: HashMap::new(),
        class_axis: HashMap::new(),
        class_ctrl: HashMap::new(),
        foot_pos: [0.0; 3],
        foot_radius: 0.0,
        home_qpos: Vec::new(),
    };
    for node in document.descendants().filter(|n| n.has_tag_name("default")) {
        let Some(class) = node.attribute("class") else {
            continue;
        };
        for child in node.children().filter(roxmltree::Node::is_element) {
            match child.tag_name().name() {
                "joint" => {
                    if let Some(range) = child.attribute("range") {
                        let r = floats(range);
                        mjcf.class_range.insert(class.to_owned(), [r[0], r[1]]);
                    }
                    if let Some(axis) = child.attribute("axis") {
                        let a = floats(axis);
                        mjcf.class_axis.insert(class.to_owned(), [a[0], a[1], a[2]]);
                    }
                }
                "motor" => {
                    if let Some(range) = child.attribute("ctrlrange") {
                        mjcf.class_ctrl.insert(class.to_owned(), floats(range)[1]);
                    }
                }
                "geom" if class == "foot" => {
                    let p = floats(child.attribute("pos").expect("foot pos"));
                    mjcf.foot_pos = [p[0], p[1], p[2]];
                    mjcf.foot_radius = floats(child.attribute("size").expect("foot size"))[0];
                }
                _ => {}
            }
        }
    }
    for body in document.descendants().filter(|n| n.has_tag_name("body")) {
        let name = body.attribute("name").expect("named body").to_owned();
        let mut entry = MjcfBody::default();
        if let Some(pos) = body.attribute("pos") {
            let p = floats(pos);
            entry.pos = [p[0], p[1], p[2]];
        }
        for child in body.children().filter(roxmltree::Node::is_element) {
            match child.tag_name().name() {
                "inertial" => {
                    entry.mass = floats(child.attribute("mass").expect("mass"))[0];
                    let p = floats(child.attribute("pos").expect("inertial pos"));
                    entry.com = [p[0], p[1], p[2]];
                    let q = floats(child.attribute("quat").expect("inertial quat"));
                    let d = floats(child.attribute("diaginertia").expect("diaginertia"));
                    let rotation =
                        Matrix::from_quat(Rotation::from_xyzw(q[1], q[2], q[3], q[0]).normalize());
                    let diagonal = Matrix::from_diagonal(Vector::new(d[0], d[1], d[2]));
                    entry.inertia = rotation * diagonal * rotation.transpose();
                }
                "joint" => {
                    let joint_name = child.attribute("name").expect("joint name").to_owned();
                    let class = child.attribute("class").expect("joint class").to_owned();
                    mjcf.joint_order.push(joint_name.clone());
                    entry.joint = Some((joint_name, class));
                }
                _ => {}
            }
        }
        mjcf.bodies.insert(name, entry);
    }
    if let Some(key) = document
        .descendants()
        .find(|n| n.has_tag_name("key") && n.attribute("name") == Some("home"))
    {
        mjcf.home_qpos = floats(key.attribute("qpos").expect("home qpos"));
    }
    mjcf
}

/// Which class default a joint class inherits its range from (front_hip/back_hip sit under hip).
fn class_axis(mjcf: &Mjcf, class: &str) -> [f32; 3] {
    mjcf.class_axis
        .get(class)
        .or_else(|| mjcf.class_axis.get("go2"))
        .copied()
        .expect("axis")
}

fn assert_close(a: f32, b: f32, tolerance: f32, what: &str) {
    assert!((a - b).abs() <= tolerance, "{what}: {a} vs reference {b}");
}

#[test]
fn go2_description_matches_the_menagerie_mjcf() {
    let Some(text) = read_reference("go2_mjcf/go2.xml") else {
        return;
    };
    let mjcf = parse_mjcf(&text);
    let go2 = RobotDescription::go2();

    let reference_mass: f32 = mjcf.bodies.values().map(|b| b.mass).sum();
    let mass = go2.total_mass_kg();
    println!("total mass {mass} kg, menagerie {reference_mass} kg");
    assert!(
        (mass - reference_mass).abs() < 0.01 * reference_mass,
        "total mass"
    );

    let base = &mjcf.bodies["base"];
    assert_close(go2.base.mass_kg, base.mass, 1e-6, "base mass");
    for leg in &go2.legs {
        for (joint, body_suffix) in leg.joints().into_iter().zip(["hip", "thigh", "calf"]) {
            let body = &mjcf.bodies[&format!("{}_{body_suffix}", leg.name)];
            let (joint_name, class) = body.joint.clone().expect("joint in body");
            assert_eq!(joint.name, joint_name);
            // Link lengths: joint frame origins within 1 mm.
            for k in 0..3 {
                assert_close(
                    joint.origin_m[k],
                    body.pos[k],
                    1e-3,
                    &format!("{} origin", joint.name),
                );
            }
            assert_eq!(joint.origin_rpy_rad, [0.0; 3]);
            // Ranges and axes equal.
            assert_eq!(
                joint.range_rad, mjcf.class_range[&class],
                "{} range",
                joint.name
            );
            assert_eq!(joint.axis, class_axis(&mjcf, &class), "{} axis", joint.name);
            let ctrl_class = if class == "knee" { "knee" } else { "go2" };
            assert_eq!(
                joint.torque_limit_n_m, mjcf.class_ctrl[ctrl_class],
                "{} torque",
                joint.name
            );
            // Mass properties.
            let link = &joint.link;
            assert_close(
                link.mass_kg,
                body.mass,
                1e-6,
                &format!("{} mass", link.name),
            );
            for k in 0..3 {
                assert_close(
                    link.com_m[k],
                    body.com[k],
                    1e-6,
                    &format!("{} com", link.name),
                );
            }
            let [ixx, iyy, izz, ixy, ixz, iyz] = link.inertia_kg_m2;
            let reference = body.inertia;
            let pairs = [
                (ixx, reference.x_axis.x),
                (iyy, reference.y_axis.y),
                (izz, reference.z_axis.z),
                (ixy, reference.y_axis.x),
                (ixz, reference.z_axis.x),
                (iyz, reference.z_axis.y),
            ];
            for (value, expected) in pairs {
                assert_close(
                    value,
                    expected,
                    1e-3 * reference.x_axis.x.abs().max(1e-6) + 2e-8,
                    &format!("{} inertia", link.name),
                );
            }
        }
        // The calf (lower leg) length: foot centre within 1 mm, same radius.
        let (foot, radius) = leg.foot_sphere().expect("foot");
        for (value, expected) in foot.iter().zip(mjcf.foot_pos) {
            assert_close(*value, expected, 1e-3, &format!("{} foot", leg.name));
        }
        assert_close(radius, mjcf.foot_radius, 1e-6, "foot radius");
    }

    // Home keyframe: base height, then joints in MJCF order (FL, FR, RL, RR).
    assert!(
        !mjcf.home_qpos.is_empty(),
        "the menagerie ships a `home` keyframe"
    );
    assert_eq!(go2.home_pose.base_height_m, mjcf.home_qpos[2]);
    let mut expected = [0.0; NUM_JOINTS];
    for (index, name) in mjcf.joint_order.iter().enumerate() {
        let slot = go2
            .joints()
            .position(|j| &j.name == name)
            .expect("joint known");
        expected[slot] = mjcf.home_qpos[7 + index];
    }
    assert_eq!(go2.home_pose.joint_pos_rad, expected, "home pose");
}

#[test]
fn unitree_urdf_loads_and_agrees_with_the_description() {
    let Some(text) = read_reference("go2_urdf/go2_description.urdf") else {
        return;
    };
    let from_urdf = description_from_urdf(&text, &UrdfMapping::default()).expect("URDF maps");
    let go2 = RobotDescription::go2();

    // The loader keeps every URDF mass (rotors, head, feet, sensors merged into their links).
    let document = roxmltree::Document::parse(&text).expect("xml");
    let urdf_mass: f32 = document
        .descendants()
        .filter(|n| n.has_tag_name("mass"))
        .map(|n| {
            n.attribute("value")
                .expect("mass value")
                .parse::<f32>()
                .expect("number")
        })
        .sum();
    assert!(
        (from_urdf.total_mass_kg() - urdf_mass).abs() < 1e-4,
        "{} vs {urdf_mass}",
        from_urdf.total_mass_kg()
    );
    // Unitree's URDF adds 12 rotors (0.089 kg each) that the menagerie models as armature.
    println!(
        "URDF total mass {urdf_mass} kg (with rotors), description {} kg",
        go2.total_mass_kg()
    );
    assert!((urdf_mass - go2.total_mass_kg()).abs() < 0.07 * urdf_mass);

    for (ours, theirs) in go2.joints().zip(from_urdf.joints()) {
        assert_eq!(ours.name, theirs.name);
        for k in 0..3 {
            assert_close(
                ours.origin_m[k],
                theirs.origin_m[k],
                1e-3,
                &format!("{} origin", ours.name),
            );
        }
        assert_eq!(ours.axis, theirs.axis, "{} axis", ours.name);
        assert_eq!(ours.range_rad, theirs.range_rad, "{} range", ours.name);
        assert_eq!(
            ours.torque_limit_n_m, theirs.torque_limit_n_m,
            "{} torque",
            ours.name
        );
        assert_eq!(
            ours.velocity_limit_rad_s, theirs.velocity_limit_rad_s,
            "{} velocity",
            ours.name
        );
        assert_eq!(
            ours.default_position_rad, theirs.default_position_rad,
            "{} default",
            ours.name
        );
    }
    for (ours, theirs) in go2.legs.iter().zip(&from_urdf.legs) {
        let (a, ra) = ours.foot_sphere().expect("foot");
        let (b, rb) = theirs.foot_sphere().expect("foot");
        for k in 0..3 {
            assert_close(a[k], b[k], 1e-3, &format!("{} foot", ours.name));
        }
        assert_eq!(ra, rb);
    }
    let head_colliders = from_urdf
        .base
        .colliders
        .iter()
        .filter(|c| c.part == super::BodyPart::Head)
        .count();
    assert_eq!(
        head_colliders, 2,
        "Head_upper and Head_lower become head colliders"
    );

    // The URDF robot simulates: it stands and its feet carry its weight.
    let mut world = Go2World::new(
        &from_urdf,
        &SimConfig::default(),
        &[TerrainCollider::flat_ground()],
    )
    .expect("world from URDF");
    let pose = from_urdf.default_joint_pos_rad();
    world.reset([0.0, 0.0, from_urdf.home_pose.base_height_m], 0.0, &pose);
    for _ in 0..(3.0 / POLICY_DT_S) as usize {
        world.step(&pose);
    }
    let s = world.state();
    let vertical: f32 = s.foot_contact_force_world_n.iter().map(|f| f[2]).sum();
    let weight = from_urdf.total_mass_kg() * GRAVITY_M_S2;
    assert!(
        (vertical - weight).abs() < 0.03 * weight,
        "{vertical} vs {weight}"
    );
    assert!(
        s.base_position_m[2] > 0.2,
        "stands: {}",
        s.base_position_m[2]
    );
}

#[test]
fn urdf_errors_name_what_is_wrong() {
    let mapping = UrdfMapping::default();
    assert!(matches!(
        description_from_urdf("<robot", &mapping),
        Err(super::SimError::InvalidXml(_))
    ));
    let err = description_from_urdf(
        "<robot name='r'><link name='base'><inertial><mass value='1'/></inertial></link></robot>",
        &mapping,
    )
    .expect_err("no legs");
    assert!(err.to_string().contains("FR_hip_joint"), "{err}");
    let Some(text) = read_reference("go2_urdf/go2_description.urdf") else {
        return;
    };
    let continuous = text.replacen(
        "<joint name=\"FL_calf_joint\" type=\"revolute\">",
        "<joint name=\"FL_calf_joint\" type=\"continuous\">",
        1,
    );
    let err = description_from_urdf(&continuous, &mapping).expect_err("continuous knee");
    assert!(err.to_string().contains("FL_calf_joint"), "{err}");
}
