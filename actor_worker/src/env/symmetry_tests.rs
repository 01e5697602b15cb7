//! The mirror tables of [`common::symmetry`] judged by the physics: two robots on one
//! tunnel course, the second in the mirror image of the first's state and acting the mirror
//! of its actions, must observe the mirror of what the first observes — proprioception,
//! history, privileged state, both polar scan halves — and earn the same rewards.
//!
//! The physics is symmetric only up to the solver's order of work (sequential impulses visit
//! the right feet before the left ones in both worlds), so the comparison starts after the
//! teleport's first two steps have settled, with a tolerance of 1 % of a vector's largest
//! value; a wrong sign or a swapped index is off by up to twice the value. A scan ray that
//! grazes an edge may hit in one world and miss in the other: up to 1 % of the rays may
//! differ.

use super::{BatchedEnv, StepOutput};
use crate::sim::RobotDescription;
use crate::terrain::{LevelScale, TerrainCourse, TerrainKind, Traversal};
use common::config::{RewardConfig, SimConfig, TerrainPreset};
use common::layout::{
    COMMAND_DIM, HISTORY_DIM, NUM_JOINTS, PRIVILEGED_DIM, PROPRIO_DIM, SCAN_HALF_DIM,
};
use common::symmetry::{Mirror, SignedPermutation};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Largest |a − mirror(b)| over a row, against the row's own scale.
fn mirror_error(mirror: &SignedPermutation, a: &[f32], b: &[f32]) -> (f32, usize) {
    let mirrored = mirror.mirrored_rows(b);
    let mut worst = (0.0f32, 0usize);
    for (index, (&x, &y)) in a.iter().zip(&mirrored).enumerate() {
        let error = (x - y).abs();
        if error > worst.0 {
            worst = (error, index);
        }
    }
    worst
}

fn assert_mirrored(name: &str, step: usize, mirror: &SignedPermutation, row: usize, all: &[f32]) {
    let a = &all[..row];
    let b = &all[row..2 * row];
    let scale = a.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-3);
    let tolerance = 2e-3 + 1e-2 * scale;
    let (error, index) = mirror_error(mirror, a, b);
    assert!(
        error <= tolerance,
        "step {step}: {name}[{index}] is {} for the robot and {} for its mirror image \
         (mirrored: {}); largest value {scale}",
        a[index],
        b[mirror.entry(index).0],
        mirror.mirrored_rows(b)[index]
    );
}

/// As [`assert_mirrored`], with up to 1 % of the values allowed to differ (edge rays).
fn assert_mostly_mirrored(name: &str, step: usize, mirror: &SignedPermutation, all: &[f32]) {
    let row = mirror.len();
    let a = &all[..row];
    let mirrored = mirror.mirrored_rows(&all[row..2 * row]);
    let off: Vec<usize> = (0..row)
        .filter(|&i| (a[i] - mirrored[i]).abs() > 1e-2)
        .collect();
    assert!(
        off.len() * 100 <= row,
        "step {step}: {name} differs from its mirror image at {} of {row} rays: {off:?}",
        off.len()
    );
}

/// Every per-robot output of a step of two environments, the second the mirror image of the
/// first: proprioception, command, privileged state and both scan halves mirrored, the
/// rewards equal; the history too once `history_settled` (its frames all postdate the
/// landing).
fn assert_output_mirrored(
    label: &str,
    step: usize,
    mirror: &Mirror,
    out: &StepOutput<'_>,
    history_settled: bool,
) {
    let name = |what: &str| format!("{label} {what}");
    assert_mirrored(
        &name("proprio"),
        step,
        &mirror.proprio,
        PROPRIO_DIM,
        out.proprio,
    );
    assert_mirrored(
        &name("command"),
        step,
        &mirror.command,
        COMMAND_DIM,
        out.command,
    );
    assert_mirrored(
        &name("privileged"),
        step,
        &mirror.privileged,
        PRIVILEGED_DIM,
        out.privileged,
    );
    assert_eq!(mirror.scan.len(), SCAN_HALF_DIM);
    assert_mostly_mirrored(&name("ground scan"), step, &mirror.scan, out.ground_scan);
    assert_mostly_mirrored(&name("space scan"), step, &mirror.scan, out.space_scan);
    if history_settled {
        assert_mirrored(
            &name("history"),
            step,
            &mirror.history,
            HISTORY_DIM,
            out.history,
        );
    }
    let (r0, r1) = (out.rewards[0], out.rewards[1]);
    assert!(
        (r0 - r1).abs() <= 1e-3 + 2e-2 * r0.abs(),
        "{label} step {step}: rewards {r0} and {r1}"
    );
}

/// One step of two environments: the first acts a sine wave over its joints (`amplitude`
/// in action units, phase by step and joint), the second its mirror image; neither episode
/// may end.
fn step_mirrored<'a>(
    env: &'a mut BatchedEnv,
    mirror: &Mirror,
    step: usize,
    amplitude: f32,
) -> StepOutput<'a> {
    let phase = step as f32 * 0.4;
    let action: Vec<f32> = (0..NUM_JOINTS)
        .map(|j| amplitude * (phase + j as f32 * 0.9).sin())
        .collect();
    let mut actions = action.clone();
    actions.extend(mirror.actions.mirrored_rows(&action));
    let out = env.step(&actions).expect("steps");
    assert!(
        !out.dones[0] && !out.dones[1],
        "step {step}: an episode ended"
    );
    out
}

#[test]
fn a_mirrored_state_simulates_to_the_mirrored_observations_scans_and_rewards() {
    let mirror = Mirror::go2();
    let robot = RobotDescription::go2();
    let sim = SimConfig {
        terrain: TerrainPreset::CrawlMix,
        domain_randomization: false,
        ..SimConfig::default()
    };
    for (kind, level) in [
        (TerrainKind::FlatTunnel, 6),
        (TerrainKind::StairsTunnelUp, 3),
    ] {
        let mut env = BatchedEnv::new(2, &sim, &RewardConfig::default(), &robot, 11)
            .expect("two environments");
        let course = TerrainCourse::generate(
            kind,
            level,
            LevelScale::from_config(&sim),
            &mut ChaCha8Rng::seed_from_u64(5),
        );
        for env_index in 0..2 {
            env.pin_course(env_index, course.clone(), Traversal::Forward, 0.4)
                .expect("pins the course");
        }
        // The robot: off the course axis, turned, every joint off its default; its mirror
        // image: y and yaw negated, the joints mirrored (hip abduction negated, sides swapped).
        let default = robot.default_joint_pos_rad();
        let offsets = [
            0.06, 0.10, -0.12, -0.03, 0.05, 0.08, 0.04, -0.07, 0.10, -0.05, 0.12, -0.06,
        ];
        let mut joints = default;
        for (q, offset) in joints.iter_mut().zip(offsets) {
            *q += offset;
        }
        let mirrored_joints: [f32; NUM_JOINTS] = mirror
            .actions
            .mirrored_rows(&joints)
            .try_into()
            .expect("12 joints");
        let start = env.world_mut(0).expect("env 0").state().base_position_m;
        let (x, z) = (start[0] + 0.1, start[2] + 0.01);
        env.world_mut(0)
            .expect("env 0")
            .reset([x, 0.05, z], 0.12, &joints);
        env.world_mut(1)
            .expect("env 1")
            .reset([x, -0.05, z], -0.12, &mirrored_joints);

        for step in 0..12 {
            let out = step_mirrored(&mut env, &mirror, step, 0.5);
            if step < 2 {
                // The teleport's landing, resolved in the solver's (asymmetric) order.
                continue;
            }
            assert_output_mirrored(&format!("{kind:?}"), step, &mirror, &out, step >= 2 + 4);
        }
    }
}

/// Left side first and right side first are one skill in mirror image: on one stairs tunnel
/// walking up (the course of issue 16, where a trained policy climbed left side first and
/// not right side first), the two traversals' own spawns, commands and heading control,
/// driven by mirrored actions, give mirrored observations and equal rewards. A course, spawn
/// or command that favoured one side would fail here.
#[test]
fn left_side_first_and_right_side_first_are_mirror_images_on_the_stairs_tunnel_up() {
    let mirror = Mirror::go2();
    let robot = RobotDescription::go2();
    let sim = SimConfig {
        terrain: TerrainPreset::CrawlMix,
        domain_randomization: false,
        reset_joint_pos_noise_rad: 0.0,
        ..SimConfig::default()
    };
    let mut env =
        BatchedEnv::new(2, &sim, &RewardConfig::default(), &robot, 11).expect("two environments");
    let course = TerrainCourse::generate(
        TerrainKind::StairsTunnelUp,
        6,
        LevelScale::from_config(&sim),
        &mut ChaCha8Rng::seed_from_u64(5),
    );
    for (env_index, traversal) in [Traversal::LeftSideFirst, Traversal::RightSideFirst]
        .into_iter()
        .enumerate()
    {
        env.pin_course(env_index, course.clone(), traversal, 0.5)
            .expect("pins the course");
    }
    for step in 0..24 {
        let out = step_mirrored(&mut env, &mirror, step, 0.4);
        // The spawn's drop to the ground is resolved in the solver's (asymmetric) order.
        const LANDED_STEP: usize = 4;
        if step < LANDED_STEP {
            continue;
        }
        assert_output_mirrored(
            "stairs tunnel up, left vs right side first",
            step,
            &mirror,
            &out,
            step >= LANDED_STEP + 4,
        );
    }
}
