//! `actor_worker record`: one evaluation episode as an MCAP file that Foxglove plays as a 3D
//! scene (issue 8 §1). A policy walks one pinned tunnel course (the eval protocol's cell:
//! terrain, relative height, direction) and every policy step is written:
//!
//! | topic | schema | content |
//! |---|---|---|
//! | `/scene/terrain` | `foxglove.SceneUpdate` | the course's colliders as cubes and triangles, once |
//! | `/scene/robot` | `foxglove.SceneUpdate` | the robot's collision shapes; parts in contact red |
//! | `/tf` | `foxglove.FrameTransforms` | `world` → `base`, for a camera that follows |
//! | `/robot/state` | `ppl.RobotState` | command, base velocity true and estimated, base height, collision states c and the estimator's ĉ (paper Fig. 6), the episode's end |
//!
//! JSON messages; the Foxglove schemas are recognised by name. In Foxglove: open the file,
//! add a 3D panel (display frame `world` or `base`) and a Plot panel with e.g.
//! `/robot/state.collision_true[1]` against `/robot/state.collision_estimated[1]`.

use crate::env::{BatchedEnv, EpisodeEnd};
use crate::offline::eval::{
    act_deterministically, pinned_tunnel_env, CellRun, EvalDirection, EvalError, EvalOptions,
    EvalTerrain,
};
use crate::sim::{BodyPart, RobotDescription, ShapeDescription, TerrainCollider};
use common::config::RunConfig;
use common::layout::{ESTIMATE_COLLISION_LOGITS, ESTIMATE_VELOCITY, NUM_JOINTS, POLICY_DT_S};
use common::live_view::LiveView;
use common::mcap_file::{object_schema, McapWriteError, McapWriter};
use common::nn::{PolicyNetworks, PolicyWorkspace};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Why a recording failed.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The course or the environment could not be built, or the policy failed.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// The file could not be created or written.
    #[error("recording {path}: {message}")]
    Write {
        /// The file.
        path: String,
        /// The cause.
        message: String,
    },
}

/// What to record.
#[derive(Debug, Clone, Copy)]
pub struct SceneOptions {
    /// The terrain.
    pub terrain: EvalTerrain,
    /// Tunnel height / 0.20 m.
    pub relative_height: f32,
    /// The direction through the tunnel.
    pub direction: EvalDirection,
    /// Longest episode (s).
    pub duration_s: f32,
    /// Commanded speed (m/s).
    pub speed_m_s: f32,
    /// Seed of the course and the robot's reset.
    pub seed: u64,
}

/// How the recorded episode went.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SceneSummary {
    /// Policy steps recorded.
    pub steps: usize,
    /// The base passed the tunnel exit.
    pub passed_exit: bool,
    /// Why the episode ended, if it ended before the recording did.
    pub ended_by: Option<&'static str>,
    /// MCAP messages written.
    pub messages: usize,
}

/// The topics, in the order their channels are added.
pub const TOPICS: [&str; 4] = ["/scene/terrain", "/scene/robot", "/tf", "/robot/state"];

const SCENE_UPDATE: &str = "foxglove.SceneUpdate";
const FRAME_TRANSFORMS: &str = "foxglove.FrameTransforms";
const ROBOT_STATE: &str = "ppl.RobotState";

/// Drawn extent of the ground half-space around the course (m).
const GROUND_DRAWN_HALF_EXTENT_M: [f32; 2] = [6.0, 3.0];

fn time(ns: u64) -> Value {
    json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

fn vector(v: Vector3<f32>) -> Value {
    json!({ "x": v.x, "y": v.y, "z": v.z })
}

fn orientation(rotation: &UnitQuaternion<f32>) -> Value {
    let q = rotation.quaternion();
    json!({ "x": q.i, "y": q.j, "z": q.k, "w": q.w })
}

fn pose(isometry: &Isometry3<f32>) -> Value {
    json!({
        "position": vector(isometry.translation.vector),
        "orientation": orientation(&isometry.rotation),
    })
}

fn color([r, g, b, a]: [f32; 4]) -> Value {
    json!({ "r": r, "g": g, "b": b, "a": a })
}

/// A scene entity with every primitive list present (empty where unused).
fn entity(ns: u64, id: &str, primitives: BTreeMap<&'static str, Vec<Value>>) -> Value {
    let mut object = json!({
        "timestamp": time(ns),
        "frame_id": "world",
        "id": id,
        "lifetime": { "sec": 0, "nsec": 0 },
        "frame_locked": false,
        "metadata": [],
    });
    for list in [
        "arrows",
        "cubes",
        "spheres",
        "cylinders",
        "lines",
        "triangles",
        "texts",
        "models",
    ] {
        object[list] = Value::Array(primitives.get(list).cloned().unwrap_or_default());
    }
    object
}

const TERRAIN_COLOR: [f32; 4] = [0.62, 0.62, 0.58, 1.0];
const CEILING_COLOR: [f32; 4] = [0.55, 0.62, 0.75, 0.45];
const ROBOT_COLOR: [f32; 4] = [0.15, 0.15, 0.17, 1.0];
const CONTACT_COLOR: [f32; 4] = [0.85, 0.1, 0.1, 1.0];

/// The course's colliders as primitives: boxes as cubes (above the robot's height:
/// translucent, so the robot stays visible under a ceiling), meshes and height fields as
/// triangle lists, the ground as a slab around the course.
fn terrain_entity(colliders: &[TerrainCollider], course_length_m: f32) -> Value {
    let mut cubes = Vec::new();
    let mut triangles = Vec::new();
    let cube = |center: Vector3<f32>, rotation: UnitQuaternion<f32>, size: Vector3<f32>| {
        let isometry = Isometry3::from_parts(Translation3::from(center), rotation);
        let tint = if center.z - 0.5 * size.z > 0.15 {
            CEILING_COLOR
        } else {
            TERRAIN_COLOR
        };
        json!({ "pose": pose(&isometry), "size": vector(size), "color": color(tint) })
    };
    let triangle_list = |points: Vec<Value>| {
        json!({
            "pose": pose(&Isometry3::identity()),
            "points": points,
            "color": color(TERRAIN_COLOR),
            "colors": [],
            "indices": [],
        })
    };
    for collider in colliders {
        match collider {
            TerrainCollider::Ground { height_m } => {
                let [hx, hy] = GROUND_DRAWN_HALF_EXTENT_M;
                cubes.push(cube(
                    Vector3::new(0.5 * course_length_m, 0.0, height_m - 0.01),
                    UnitQuaternion::identity(),
                    Vector3::new(2.0 * hx, 2.0 * hy, 0.02),
                ));
            }
            TerrainCollider::Box {
                center_m,
                half_extents_m,
                yaw_rad,
            } => cubes.push(cube(
                Vector3::from(*center_m),
                UnitQuaternion::from_euler_angles(0.0, 0.0, *yaw_rad),
                2.0 * Vector3::from(*half_extents_m),
            )),
            TerrainCollider::TiltedBox {
                center_m,
                half_extents_m,
                yaw_rad,
                pitch_rad,
            } => cubes.push(cube(
                Vector3::from(*center_m),
                UnitQuaternion::from_euler_angles(0.0, 0.0, *yaw_rad)
                    * UnitQuaternion::from_euler_angles(0.0, *pitch_rad, 0.0),
                2.0 * Vector3::from(*half_extents_m),
            )),
            TerrainCollider::TriMesh {
                vertices_m,
                triangles: faces,
            } => {
                let points = faces
                    .iter()
                    .flatten()
                    .filter_map(|&i| vertices_m.get(i as usize))
                    .map(|v| vector(Vector3::from(*v)))
                    .collect();
                triangles.push(triangle_list(points));
            }
            TerrainCollider::HeightField {
                center_m,
                spacing_m,
                rows,
                columns,
                heights_m,
            } => {
                let at = |row: usize, column: usize| {
                    let x =
                        center_m[0] + (column as f32 - (*columns as f32 - 1.0) / 2.0) * spacing_m;
                    let y = center_m[1] + (row as f32 - (*rows as f32 - 1.0) / 2.0) * spacing_m;
                    let z = heights_m
                        .get(row * columns + column)
                        .copied()
                        .unwrap_or(0.0);
                    vector(Vector3::new(x, y, z))
                };
                let mut points = Vec::new();
                for row in 0..rows.saturating_sub(1) {
                    for column in 0..columns.saturating_sub(1) {
                        for (r, c) in [(0, 0), (0, 1), (1, 1), (0, 0), (1, 1), (1, 0)] {
                            points.push(at(row + r, column + c));
                        }
                    }
                }
                triangles.push(triangle_list(points));
            }
        }
    }
    entity(
        0,
        "terrain",
        BTreeMap::from([("cubes", cubes), ("triangles", triangles)]),
    )
}

fn isometry_from((position, [x, y, z, w]): ([f32; 3], [f32; 4])) -> Isometry3<f32> {
    Isometry3::from_parts(
        Translation3::from(Vector3::from(position)),
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
    )
}

/// Whether the collider of `part` on `leg` is in contact in `state` (the collision states
/// for head, base, hips; the eq. 8 contacts for feet, thighs, calves).
fn in_contact(state: &crate::sim::RobotState, part: BodyPart, leg: Option<usize>) -> bool {
    match (part, leg) {
        (BodyPart::Head, _) => state.body_collisions[0],
        (BodyPart::Trunk, _) | (_, None) => state.body_collisions[1],
        (BodyPart::Hip, Some(leg)) => state.body_collisions[2 + leg],
        (BodyPart::Foot, Some(leg)) => state.leg_part_contacts[leg][0],
        (BodyPart::Thigh, Some(leg)) => state.leg_part_contacts[leg][1],
        (BodyPart::Calf, Some(leg)) => state.leg_part_contacts[leg][2],
    }
}

/// The robot's collision shapes at their world poses.
fn robot_entity(ns: u64, env: &BatchedEnv, robot: &RobotDescription) -> Value {
    let Some(world) = env.world(0) else {
        return entity(ns, "robot", BTreeMap::new());
    };
    let state = world.state();
    let link_poses = world.link_poses_world();
    let mut links = vec![(&robot.base, None)];
    for (leg_index, leg) in robot.legs.iter().enumerate() {
        for joint in leg.joints() {
            links.push((&joint.link, Some(leg_index)));
        }
    }
    let (mut cubes, mut spheres, mut cylinders) = (Vec::new(), Vec::new(), Vec::new());
    for ((link, leg), &link_pose) in links.into_iter().zip(link_poses.iter()) {
        let link_world = isometry_from(link_pose);
        for collider in &link.colliders {
            let [roll, pitch, yaw] = collider.rpy_rad;
            let local = Isometry3::from_parts(
                Translation3::from(Vector3::from(collider.position_m)),
                UnitQuaternion::from_euler_angles(roll, pitch, yaw),
            );
            let collider_world = link_world * local;
            let tint = color(if in_contact(state, collider.part, leg) {
                CONTACT_COLOR
            } else {
                ROBOT_COLOR
            });
            match collider.shape {
                ShapeDescription::Box { half_extents_m } => cubes.push(json!({
                    "pose": pose(&collider_world),
                    "size": vector(2.0 * Vector3::from(half_extents_m)),
                    "color": tint,
                })),
                ShapeDescription::Sphere { radius_m } => spheres.push(json!({
                    "pose": pose(&collider_world),
                    "size": vector(Vector3::repeat(2.0 * radius_m)),
                    "color": tint,
                })),
                // Foxglove's cylinders run along z, as the description's do.
                ShapeDescription::Cylinder {
                    radius_m,
                    half_length_m,
                } => cylinders.push(json!({
                    "pose": pose(&collider_world),
                    "size": vector(Vector3::new(2.0 * radius_m, 2.0 * radius_m, 2.0 * half_length_m)),
                    "bottom_scale": 1.0,
                    "top_scale": 1.0,
                    "color": tint,
                })),
                ShapeDescription::Capsule { a_m, b_m, radius_m } => {
                    let (a, b) = (Vector3::from(a_m), Vector3::from(b_m));
                    let axis = b - a;
                    let rotation = UnitQuaternion::rotation_between(&Vector3::z(), &axis)
                        .unwrap_or_else(|| {
                            UnitQuaternion::from_euler_angles(std::f32::consts::PI, 0.0, 0.0)
                        });
                    let middle = Isometry3::from_parts(Translation3::from(0.5 * (a + b)), rotation);
                    cylinders.push(json!({
                        "pose": pose(&(collider_world * middle)),
                        "size": vector(Vector3::new(2.0 * radius_m, 2.0 * radius_m, axis.norm())),
                        "bottom_scale": 1.0,
                        "top_scale": 1.0,
                        "color": tint.clone(),
                    }));
                    for end in [a, b] {
                        let cap = collider_world * Isometry3::from_parts(Translation3::from(end), UnitQuaternion::identity());
                        spheres.push(json!({
                            "pose": pose(&cap),
                            "size": vector(Vector3::repeat(2.0 * radius_m)),
                            "color": tint.clone(),
                        }));
                    }
                }
            }
        }
    }
    entity(
        ns,
        "robot",
        BTreeMap::from([
            ("cubes", cubes),
            ("spheres", spheres),
            ("cylinders", cylinders),
        ]),
    )
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// The MCAP writer and its channels, in [`TOPICS`] order.
struct Recording {
    writer: McapWriter,
    channels: [u16; 4],
}

impl From<McapWriteError> for SceneError {
    fn from(error: McapWriteError) -> Self {
        SceneError::Write {
            path: error.path,
            message: error.message,
        }
    }
}

impl Recording {
    fn create(path: &Path, live: Option<Arc<LiveView>>) -> Result<Self, SceneError> {
        let mut writer = McapWriter::create(
            path,
            concat!("ppl-rs actor_worker ", env!("CARGO_PKG_VERSION")),
        )?;
        writer.mirror_to(live);
        let scene = object_schema(SCENE_UPDATE, &["deletions", "entities"]);
        let transforms = object_schema(FRAME_TRANSFORMS, &["transforms"]);
        let state = object_schema(
            ROBOT_STATE,
            &[
                "time_s",
                "command",
                "base_velocity",
                "base_velocity_estimated",
                "base_height_m",
                "collision_names",
                "collision_true",
                "collision_estimated",
                "collision_probability",
                "episode_end",
            ],
        );
        let mut channels = [0u16; 4];
        for (index, (topic, (name, data))) in TOPICS
            .iter()
            .zip([
                (SCENE_UPDATE, &scene),
                (SCENE_UPDATE, &scene),
                (FRAME_TRANSFORMS, &transforms),
                (ROBOT_STATE, &state),
            ])
            .enumerate()
        {
            channels[index] = writer.add_channel(topic, name, data)?;
        }
        Ok(Self { writer, channels })
    }

    fn write(&mut self, topic: usize, ns: u64, message: &Value) -> Result<(), SceneError> {
        Ok(self.writer.write(self.channels[topic], ns, message)?)
    }

    fn finish(self) -> Result<usize, SceneError> {
        Ok(self.writer.finish()? as usize)
    }
}

/// Runs `networks` (deterministic: the action mean) on one course of `options` and records
/// the episode into `path`. Log times start at 0 and advance by the policy dt.
///
/// With `live`, the episode also plays on that live view at real time (one policy step per
/// 20 ms of wall time), the terrain re-sent every second so that a client connecting late
/// sees it; without, it runs as fast as it can.
///
/// # Errors
/// [`SceneError`] when the course cannot be built, the policy returns non-finite actions, or
/// the file cannot be written.
pub fn record_scene(
    networks: &PolicyNetworks,
    config: &RunConfig,
    robot: &RobotDescription,
    options: &SceneOptions,
    path: &Path,
    live: Option<Arc<LiveView>>,
) -> Result<SceneSummary, SceneError> {
    let cell = CellRun {
        terrain: options.terrain,
        difficulty: options.terrain.difficulty(options.relative_height)?,
        direction: options.direction,
        seed: options.seed,
    };
    let eval_options = EvalOptions {
        robots: 1,
        seeds: 1,
        first_seed: options.seed,
        duration_s: options.duration_s,
        speed_m_s: options.speed_m_s,
        terrains: vec![(options.terrain, vec![options.relative_height])],
        directions: vec![options.direction],
        sample_actions: false,
    };
    let (mut env, exits_m) = pinned_tunnel_env(config, robot, &cell, 1, &eval_options)?;
    let real_time = live.is_some();
    let mut recording = Recording::create(path, live)?;
    let terrain = env.course(0).map(|course| {
        json!({ "deletions": [], "entities": [terrain_entity(&course.colliders, course.length_m)] })
    });
    if let Some(terrain) = &terrain {
        recording.write(0, 0, terrain)?;
    }
    let started = Instant::now();
    let step_ns = (f64::from(POLICY_DT_S) * 1e9).round() as u64;
    let steps_per_second = (1.0 / POLICY_DT_S).round() as usize;
    let steps = (options.duration_s / POLICY_DT_S).round() as usize;
    let mut workspace = PolicyWorkspace::new(networks, 1);
    let mut actions = [0.0f32; NUM_JOINTS];
    let mut summary = SceneSummary {
        steps: 0,
        passed_exit: false,
        ended_by: None,
        messages: 0,
    };
    for step in 1..=steps {
        // The command this step is taken under (ω_z from the heading control).
        let command = env
            .commands()
            .next()
            .map(|c| c.to_array())
            .unwrap_or_default();
        let estimate =
            act_deterministically(networks, &env, &mut workspace, &mut actions)?.to_vec();
        let done = env.step(&actions).map_err(EvalError::from)?.dones[0];
        // Whole nanoseconds per step first: the f32 dt is 0.0199999996 s, whose product with
        // the step drifts off the 20 ms grid.
        let ns = step as u64 * step_ns;
        if real_time {
            let due = started + Duration::from_nanos(ns);
            std::thread::sleep(due.saturating_duration_since(Instant::now()));
            if let Some(terrain) = terrain.as_ref().filter(|_| step % steps_per_second == 0) {
                recording.write(0, ns, terrain)?;
            }
        }
        summary.steps = step;
        if done {
            let ended = env.take_episode_summary();
            summary.ended_by = EpisodeEnd::ALL
                .iter()
                .find(|end| ended.ended_by(**end) > 0)
                .map(|end| end.name());
            let state = json!({ "time_s": ns as f64 * 1e-9, "episode_end": summary.ended_by });
            recording.write(3, ns, &state)?;
            break;
        }
        let Some(world) = env.world(0) else { break };
        let state = world.state();
        let base = isometry_from((state.base_position_m, state.base_orientation_xyzw));
        let velocity_base = base
            .rotation
            .inverse_transform_vector(&Vector3::from(state.base_lin_vel_world_m_s));
        if state.base_position_m[0] >= exits_m[0] {
            summary.passed_exit = true;
        }
        let robot_update = json!({ "deletions": [], "entities": [robot_entity(ns, &env, robot)] });
        recording.write(1, ns, &robot_update)?;
        let transforms = json!({ "transforms": [{
            "timestamp": time(ns),
            "parent_frame_id": "world",
            "child_frame_id": "base",
            "translation": vector(base.translation.vector),
            "rotation": orientation(&base.rotation),
        }]});
        recording.write(2, ns, &transforms)?;
        let logits = &estimate[ESTIMATE_COLLISION_LOGITS];
        let probabilities: Vec<f32> = logits.iter().map(|l| sigmoid(*l)).collect();
        let state_message = json!({
            "time_s": ns as f64 * 1e-9,
            "command": command,
            "base_velocity": vector(velocity_base),
            "base_velocity_estimated": estimate[ESTIMATE_VELOCITY],
            "base_height_m": state.base_position_m[2],
            "collision_names": common::layout::COLLISION_NAMES,
            "collision_true": state.body_collisions.map(u8::from),
            "collision_estimated": probabilities.iter().map(|p| u8::from(*p > 0.5)).collect::<Vec<_>>(),
            "collision_probability": probabilities,
            "passed_exit": summary.passed_exit,
            "episode_end": Value::Null,
        });
        recording.write(3, ns, &state_message)?;
    }
    summary.messages = recording.finish()?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::offline::eval::tests::small_policy;

    #[test]
    fn a_recording_opens_with_the_documented_channels_and_foxglove_schemas() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("scene.mcap");
        let options = SceneOptions {
            terrain: EvalTerrain::FlatTunnel,
            relative_height: 1.5,
            direction: EvalDirection::Forward,
            duration_s: 0.5,
            speed_m_s: 0.5,
            seed: 2,
        };
        let summary = record_scene(
            &small_policy(),
            &RunConfig::default(),
            &RobotDescription::go2(),
            &options,
            &path,
            None,
        )
        .expect("records");
        assert!(summary.steps >= 1 && summary.steps <= 25, "{summary:?}");
        let bytes = std::fs::read(&path).expect("read");
        let mut per_topic: BTreeMap<String, (String, usize)> = BTreeMap::new();
        for message in mcap::MessageStream::new(&bytes).expect("mcap") {
            let message = message.expect("message");
            let schema = message.channel.schema.as_ref().expect("schema");
            assert_eq!(message.channel.message_encoding, "json");
            let value: Value = serde_json::from_slice(&message.data).expect("json");
            let entry = per_topic
                .entry(message.channel.topic.clone())
                .or_insert((schema.name.clone(), 0));
            entry.1 += 1;
            if message.channel.topic == "/scene/terrain" {
                // The ground slab and the tunnel's boxes.
                let cubes = value["entities"][0]["cubes"].as_array().map_or(0, Vec::len);
                assert!(cubes >= 2, "{cubes} terrain cubes");
            }
            if message.channel.topic == "/scene/robot" {
                let robot = &value["entities"][0];
                assert_eq!(robot["frame_id"], "world");
                // Trunk and head boxes, hips, thighs, calves, feet: every collider is drawn.
                let drawn = ["cubes", "spheres", "cylinders"]
                    .iter()
                    .map(|list| robot[*list].as_array().map_or(0, Vec::len))
                    .sum::<usize>();
                assert!(drawn >= 13, "{drawn} primitives");
            }
        }
        assert_eq!(per_topic["/scene/terrain"], (SCENE_UPDATE.to_owned(), 1));
        assert_eq!(per_topic["/scene/robot"].0, SCENE_UPDATE);
        assert_eq!(per_topic["/tf"].0, FRAME_TRANSFORMS);
        assert_eq!(per_topic["/robot/state"].0, ROBOT_STATE);
        assert_eq!(
            summary.messages,
            per_topic.values().map(|v| v.1).sum::<usize>()
        );
        let summary_bytes = mcap::Summary::read(&bytes)
            .expect("summary")
            .expect("present");
        assert_eq!(summary_bytes.channels.len(), TOPICS.len());
    }

    #[test]
    fn an_unwritable_path_is_a_clear_error() {
        let dir = tempfile::tempdir().expect("temp dir");
        let options = SceneOptions {
            terrain: EvalTerrain::FlatTunnel,
            relative_height: 1.5,
            direction: EvalDirection::Right,
            duration_s: 0.1,
            speed_m_s: 0.5,
            seed: 1,
        };
        let error = record_scene(
            &small_policy(),
            &RunConfig::default(),
            &RobotDescription::go2(),
            &options,
            &dir.path().join("no/such/folder/scene.mcap"),
            None,
        )
        .expect_err("no folder");
        assert!(error.to_string().contains("no/such/folder"), "{error}");
        let too_low = SceneOptions {
            relative_height: 0.5,
            ..options
        };
        let error = record_scene(
            &small_policy(),
            &RunConfig::default(),
            &RobotDescription::go2(),
            &too_low,
            &dir.path().join("scene.mcap"),
            None,
        )
        .expect_err("too low");
        assert!(error.to_string().contains("outside"), "{error}");
    }
}
