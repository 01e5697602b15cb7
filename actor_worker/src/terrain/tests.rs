//! Geometry of every generator, and the collision states against tunnel ceilings and walls.

use super::*;
use crate::env::reward::{is_stuck, PostCollisionWindow};
use crate::env::{standing_base_height_m, Command};
use crate::sim::{Go2World, RobotDescription};
use common::config::SimConfig;
use common::layout::POLICY_DT_S;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn world_on(course: &TerrainCourse) -> Go2World {
    Go2World::new(
        &RobotDescription::go2(),
        &SimConfig::default(),
        &course.colliders,
    )
    .expect("course builds a world")
}

#[test]
fn the_mix_deals_environments_in_the_table_ii_proportions() {
    let total: f32 = TerrainKind::CRAWL_MIX.iter().map(|(_, share)| share).sum();
    assert!((total - 1.0).abs() < 1e-6);
    let mut counts = [0; TerrainKind::COUNT];
    for env in 0..100 {
        counts[TerrainKind::for_env(env, 100) as usize] += 1;
    }
    assert_eq!(&counts[..7], &[5, 5, 20, 15, 20, 15, 20]);
    assert_eq!(counts[TerrainKind::Flat as usize], 0);
}

#[test]
fn fixed_traversals_follow_their_shares_in_every_block() {
    // Equal shares: the plain cycle forward, backward, left, right.
    let equal = Traversal::fixed_for_envs(12, [1.0; 4]);
    for (env, traversal) in equal.iter().enumerate() {
        assert_eq!(*traversal, Traversal::ALL[env % 4]);
    }
    // Right side first twice the others: 2/5 of every window of five, and of each kind's
    // contiguous block of environments within one environment of its share.
    let shares = [1.0, 1.0, 1.0, 2.0];
    let traversals = Traversal::fixed_for_envs(500, shares);
    let count = |block: &[Traversal], t: Traversal| block.iter().filter(|x| **x == t).count();
    for window in traversals.chunks(5) {
        assert_eq!(count(window, Traversal::RightSideFirst), 2, "{window:?}");
        for t in &Traversal::ALL[..3] {
            assert_eq!(count(window, *t), 1, "{window:?}");
        }
    }
    for (start, len) in [(0, 37), (37, 101), (138, 256), (394, 106)] {
        let block = &traversals[start..start + len];
        for (t, share) in Traversal::ALL.iter().zip(shares) {
            let expected = share / 5.0 * len as f32;
            let got = count(block, *t) as f32;
            assert!(
                (got - expected).abs() <= 1.5,
                "{t:?}: {got} of {len}, {expected}"
            );
        }
    }
    // A zero share is never given, wherever it stands; one non-zero share takes everything.
    for zero in 0..4 {
        let mut shares = [1.0; 4];
        shares[zero] = 0.0;
        let traversals = Traversal::fixed_for_envs(40, shares);
        assert_eq!(count(&traversals, Traversal::ALL[zero]), 0, "{shares:?}");
    }
    let only_left = Traversal::fixed_for_envs(9, [0.0, 0.0, 3.0, 0.0]);
    assert!(only_left.iter().all(|t| *t == Traversal::LeftSideFirst));
    // Uneven shares over many environments: every total within one of its target.
    let shares = [0.1, 0.2, 0.3, 0.4];
    let traversals = Traversal::fixed_for_envs(4096, shares);
    for (t, share) in Traversal::ALL.iter().zip(shares) {
        let got = count(&traversals, *t) as f32;
        assert!((got - share * 4096.0).abs() <= 1.0, "{t:?}: {got}");
    }
}

#[test]
fn curriculum_levels_span_the_table_ii_ranges() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut course =
        |kind, level| TerrainCourse::generate(kind, level, LevelScale::table_ii(10), &mut rng);
    let slope = |c: &TerrainCourse| c.slope_rad.expect("slope");
    let step = |c: &TerrainCourse| c.stairs.expect("stairs").height_m;
    let clearance = |c: &TerrainCourse| c.tunnel.expect("tunnel").clearance_m;
    let close = |a: f32, b: f32| (a - b).abs() < 1e-6;
    for kind in [TerrainKind::SlopeUp, TerrainKind::SlopeDown] {
        assert!(close(slope(&course(kind, 0)), 0.05) && close(slope(&course(kind, 9)), 0.4));
    }
    for kind in [TerrainKind::StairsUp, TerrainKind::StairsDown] {
        assert!(close(step(&course(kind, 0)), 0.05) && close(step(&course(kind, 9)), 0.15));
    }
    for kind in [TerrainKind::StairsTunnelUp, TerrainKind::StairsTunnelDown] {
        let (easy, hard) = (course(kind, 0), course(kind, 9));
        assert!(close(step(&easy), 0.05) && close(step(&hard), 0.1));
        assert!(close(clearance(&easy), 0.35) && close(clearance(&hard), 0.25));
    }
    let (easy, hard) = (
        course(TerrainKind::FlatTunnel, 0),
        course(TerrainKind::FlatTunnel, 9),
    );
    assert!(close(clearance(&easy), 0.4) && close(clearance(&hard), 0.22));
    // Levels beyond the last clamp to it; a middle level lies in between.
    assert_eq!(course(TerrainKind::FlatTunnel, 20).level, 9);
    let middle = clearance(&course(TerrainKind::FlatTunnel, 5));
    assert!(middle < 0.4 && middle > 0.22);
}

#[test]
fn entry_levels_close_on_table_ii_from_no_obstacle() {
    let scale = LevelScale {
        entry_levels: 3,
        table_levels: 10,
    };
    assert_eq!(scale.count(), 13);
    let difficulties: Vec<f32> = (0..13).map(|level| scale.difficulty(level)).collect();
    assert!(difficulties.windows(2).all(|pair| pair[0] < pair[1]));
    assert_eq!(
        (difficulties[0], difficulties[3], difficulties[12]),
        (-1.0, 0.0, 1.0)
    );

    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut course = |kind, level| TerrainCourse::generate(kind, level, scale, &mut rng);
    let slope = |c: &TerrainCourse| c.slope_rad.expect("slope");
    let step = |c: &TerrainCourse| c.stairs.expect("stairs").height_m;
    let clearance = |c: &TerrainCourse| c.tunnel.expect("tunnel").clearance_m;
    let close = |a: f32, b: f32| (a - b).abs() < 1e-6;
    // Level 0: no obstacle. The ground is flat under every course and a standing Go2
    // (0.40 m) fits under every ceiling.
    for kind in TerrainKind::CRAWL_MIX.map(|(kind, _)| kind) {
        let entry = course(kind, 0);
        assert_eq!(entry.level, 0);
        for step in 0..80 {
            let x = -1.0 + 0.05 * step as f32;
            assert_eq!(entry.ground.height_m(x, 0.0), 0.0, "{kind:?} at x {x}");
        }
        if let Some(tunnel) = entry.tunnel {
            assert!(close(tunnel.clearance_m, ENTRY_CLEARANCE_M) && tunnel.clearance_m > 0.45);
        }
        world_on(&entry);
    }
    // Level 1 lies a third of the way to Table II's easiest, which is level 3; the last level
    // is Table II's hardest.
    assert!(close(step(&course(TerrainKind::StairsUp, 1)), 0.05 / 3.0));
    assert!(close(
        clearance(&course(TerrainKind::FlatTunnel, 1)),
        0.5 - 0.1 / 3.0
    ));
    assert!(close(slope(&course(TerrainKind::SlopeDown, 3)), 0.05));
    assert!(close(step(&course(TerrainKind::StairsDown, 3)), 0.05));
    let easiest = course(TerrainKind::StairsTunnelUp, 3);
    assert!(close(step(&easiest), 0.05) && close(clearance(&easiest), 0.35));
    assert!(close(clearance(&course(TerrainKind::FlatTunnel, 3)), 0.4));
    assert!(close(clearance(&course(TerrainKind::FlatTunnel, 12)), 0.22));
    assert!(close(slope(&course(TerrainKind::SlopeUp, 12)), 0.4));
    // Without entry levels, level 0 is Table II's easiest.
    assert_eq!(LevelScale::table_ii(10).difficulty(0), 0.0);
    assert_eq!(LevelScale::table_ii(1).difficulty(0), 1.0);
}

#[test]
fn terrain_parameters_are_randomized_within_table_iii() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut widths = Vec::new();
    for _ in 0..50 {
        let stairs = TerrainCourse::generate(
            TerrainKind::StairsTunnelUp,
            4,
            LevelScale::table_ii(10),
            &mut rng,
        );
        let spec = stairs.stairs.expect("stairs");
        let tunnel = stairs.tunnel.expect("tunnel");
        assert!((0.25..=0.3).contains(&spec.width_m));
        assert!((0.75..=1.0).contains(&tunnel.start_m));
        assert!((0.8..=1.2).contains(&(tunnel.end_m - tunnel.start_m)));
        // The stairs run under the whole tunnel.
        assert!(spec.start_m + spec.steps as f32 * spec.width_m > tunnel.end_m);
        widths.push(spec.width_m);
    }
    let spread = widths.iter().cloned().fold(f32::MIN, f32::max)
        - widths.iter().cloned().fold(f32::MAX, f32::min);
    assert!(spread > 0.03, "stair widths barely vary: {spread}");
}

#[test]
fn colliders_match_the_ground_profile_and_the_ceilings_the_clearance() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let with_entry = LevelScale {
        entry_levels: 2,
        table_levels: 10,
    };
    let table_ii = LevelScale::table_ii(10);
    for kind in TerrainKind::ALL {
        for (scale, level) in [
            (table_ii, 0),
            (table_ii, 9),
            (with_entry, 0),
            (with_entry, 1),
        ] {
            let course = TerrainCourse::generate(kind, level, scale, &mut rng);
            let world = world_on(&course);
            let mut x = -0.5;
            while x < 4.0 {
                // Stay clear of risers: sample the middle of a 5 cm cell.
                let ground = course.ground.height_m(x, 0.1);
                let near_riser = course.stairs.is_some_and(|s| {
                    let phase = (x - s.start_m) / s.width_m;
                    (phase - phase.round()).abs() * s.width_m < 0.01
                });
                if !near_riser {
                    let origin = [x, 0.1, ground + 0.1];
                    let down = world
                        .cast_terrain_ray(origin, [0.0, 0.0, -1.0], 1.0)
                        .expect("ground below");
                    assert!(
                        (down - 0.1).abs() < 2e-3,
                        "{kind:?} level {level} of {scale:?} x {x}: ground {} vs profile {ground}",
                        origin[2] - down
                    );
                    if let Some(tunnel) = course.tunnel {
                        if x > tunnel.start_m + 0.02 && x < tunnel.end_m - 0.02 {
                            let up = world
                                .cast_terrain_ray(origin, [0.0, 0.0, 1.0], 2.0)
                                .expect("ceiling above");
                            let ceiling = origin[2] + up;
                            let reference =
                                course.stairs.map_or(0.0, |stairs| stairs.slope_plane_m(x));
                            assert!(
                                (ceiling - reference - tunnel.clearance_m).abs() < 2e-3,
                                "{kind:?} level {level} of {scale:?} x {x}: ceiling {ceiling}, plane \
                                 {reference}, clearance {}",
                                tunnel.clearance_m
                            );
                        }
                    }
                }
                x += 0.05;
            }
            if let Some(tunnel) = course.tunnel {
                // Side walls close the corridor from the spawn point to past the exit: a
                // sideways ray stops at 0.6 m, also above the ceiling's underside.
                let middle = 0.5 * (tunnel.start_m + tunnel.end_m);
                for x in [0.0, middle, tunnel.end_m + 0.3] {
                    let inside = x > tunnel.start_m && x < tunnel.end_m;
                    for (y_direction, z_above) in [(1.0, 0.1), (-1.0, 0.1), (1.0, 0.45)] {
                        if inside && z_above > 0.2 {
                            continue;
                        }
                        let z = course.ground.height_m(x, 0.0) + z_above;
                        let side = world
                            .cast_terrain_ray([x, 0.0, z], [0.0, y_direction, 0.0], 2.0)
                            .expect("wall");
                        assert!(
                            (side - TUNNEL_HALF_WIDTH_M).abs() < 1e-3,
                            "{kind:?} at x {x}: {side}"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn stairs_plane_touches_every_upper_corner() {
    for up in [true, false] {
        let spec = StairSpec {
            start_m: 0.5,
            width_m: 0.27,
            height_m: 0.08,
            steps: 9,
            up,
        };
        let (_, profile) = stairs::staircase(0.5, 0.27, 0.08, 9, up);
        for step in 0..9 {
            // The upper corner is the nosing at the edge between a step and the lower one.
            let edge = 0.5 + (step + usize::from(!up)) as f32 * 0.27;
            let top = if up {
                profile.height_m(edge + 1e-3, 0.0)
            } else {
                profile.height_m(edge - 1e-3, 0.0)
            };
            assert!(
                (spec.slope_plane_m(edge) - top).abs() < 1e-4,
                "up {up} step {step}"
            );
        }
    }
}

/// A Go2 at its default pose with the feet just on the ground of `course`, base at `xy`,
/// turned by `yaw`.
fn standing_on(course: &TerrainCourse, xy: [f32; 2], yaw: f32) -> (Go2World, [f32; 12]) {
    let robot = RobotDescription::go2();
    let pose = robot.default_joint_pos_rad();
    let mut world = world_on(course);
    let height = course.ground.height_m(xy[0], xy[1]) + standing_base_height_m(&robot, &pose);
    world.reset([xy[0], xy[1], height], yaw, &pose);
    (world, pose)
}

#[test]
fn a_robot_standing_up_into_a_low_ceiling_reports_the_base_collision() {
    // A ceiling at 0.33 m over flat ground: the standing Go2's trunk top is at ≈ 0.37 m.
    let course = TerrainCourse {
        colliders: vec![
            TerrainCollider::flat_ground(),
            box_between([-1.0, -1.0, 0.33], [1.0, 1.0, 0.43]),
        ],
        ..TerrainCourse::flat()
    };
    let robot = RobotDescription::go2();
    let pose = robot.default_joint_pos_rad();
    let mut world = world_on(&course);
    world.reset([0.0, 0.0, 0.25], 0.0, &pose);
    // Stand up into the ceiling.
    let mut pressed = [false; 6];
    let mut peak = [0.0_f32; 3];
    for _ in 0..50 {
        world.step(&pose);
        let state = world.state();
        for (flag, touched) in pressed.iter_mut().zip(state.body_collisions) {
            *flag |= touched;
        }
        if state.body_contact_force_world_n[1][2] < peak[2] {
            peak = state.body_contact_force_world_n[1];
        }
    }
    let state = world.state();
    assert!(
        pressed[1],
        "base under the ceiling: {:?}",
        state.body_collisions
    );
    assert!(
        state.body_collisions[1],
        "still pressed: {:?}",
        state.body_collisions
    );
    let [fx, fy, fz] = peak;
    assert!(fz < -5.0, "the ceiling pushes the base down: {peak:?} N");
    // A ceiling pushes mostly down; eq. 9's horizontal part is its friction only.
    assert!(fx.hypot(fy) < fz.abs(), "{peak:?}");
}

#[test]
fn walking_into_a_wall_sets_head_collision_horizontal_force_and_the_stuck_window() {
    // A wall 0.35 m ahead of the base; the robot is pushed into it along +x.
    let course = TerrainCourse {
        colliders: vec![
            TerrainCollider::flat_ground(),
            box_between([0.35, -1.0, 0.0], [0.5, 1.0, 1.0]),
        ],
        ..TerrainCourse::flat()
    };
    let (mut world, pose) = standing_on(&course, [0.0, 0.0], 0.0);
    let command = Command {
        lin_vel_xy_m_s: [0.5, 0.0],
        ang_vel_z_rad_s: 0.0,
    };
    world.set_external_force([60.0, 0.0, 0.0], [0.0; 3]);
    let mut window = PostCollisionWindow::default();
    let mut stuck_steps = 0;
    let mut head_force_x = 0.0_f32;
    for _ in 0..40 {
        world.step(&pose);
        let state = world.state();
        let stuck = is_stuck(
            &state.body_collisions,
            state.base_lin_vel_world_m_s,
            &command,
            0.2,
        );
        if stuck {
            stuck_steps += 1;
            assert!(window.update(true, 0.04, POLICY_DT_S));
        } else {
            window.update(false, 0.04, POLICY_DT_S);
        }
        head_force_x = head_force_x.min(state.body_contact_force_world_n[0][0]);
    }
    let state = *world.state();
    assert!(
        state.body_collisions[0],
        "head on the wall: {:?}",
        state.body_collisions
    );
    assert!(
        head_force_x < -20.0,
        "the wall pushes the head back: {head_force_x} N"
    );
    assert!(stuck_steps > 10, "stuck for {stuck_steps} steps");
    // Release and pull back: the robot escapes; the window stays open for the escape step
    // and one more (Δt = 0.04 s = 2 policy steps), then closes.
    world.set_external_force([-80.0, 0.0, 0.0], [0.0; 3]);
    let mut open_after_escape = Vec::new();
    let mut escaped = false;
    for _ in 0..40 {
        world.step(&pose);
        let state = world.state();
        let stuck = is_stuck(
            &state.body_collisions,
            state.base_lin_vel_world_m_s,
            &command,
            0.2,
        );
        let open = window.update(stuck, 0.04, POLICY_DT_S);
        if !stuck {
            escaped = true;
        }
        if escaped {
            open_after_escape.push(open);
            if stuck {
                panic!("stuck again after escaping");
            }
        }
    }
    assert!(escaped, "never escaped the wall");
    assert_eq!(&open_after_escape[..3], &[true, true, false]);
    assert!(open_after_escape[2..].iter().all(|open| !open));
}

#[test]
fn a_sideways_push_into_a_tunnel_wall_sets_the_hip_collisions() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let course = TerrainCourse::generate(
        TerrainKind::FlatTunnel,
        0,
        LevelScale::table_ii(10),
        &mut rng,
    );
    let tunnel = course.tunnel.expect("tunnel");
    let x = 0.5 * (tunnel.start_m + tunnel.end_m);
    // Base 0.45 m from the right wall's inner face (at y = −0.6): the hips are ≈ 0.14 m
    // outboard of the base, so a push to −y brings the right hips against the wall.
    let (mut world, pose) = standing_on(&course, [x, -0.3], 0.0);
    world.set_external_force([0.0, -50.0, 0.0], [0.0; 3]);
    let mut right_hips = false;
    let mut lateral_force = 0.0_f32;
    for _ in 0..60 {
        world.step(&pose);
        let state = world.state();
        // FR (2) and RR (4) hips are on the right (−y) side.
        right_hips |= state.body_collisions[2] || state.body_collisions[4];
        for part in [2, 4] {
            lateral_force = lateral_force.max(state.body_contact_force_world_n[part][1]);
        }
    }
    assert!(
        right_hips,
        "right hips never touched: {:?}",
        world.state().body_collisions
    );
    assert!(
        lateral_force > 5.0,
        "the wall pushes the hips to +y: {lateral_force} N"
    );
}

#[test]
fn a_ceiling_over_the_head_sets_only_the_head_collision() {
    // The head (x ≈ 0.29 m in the base frame, top ≈ 0.055 m above the base) under a ceiling
    // 2 cm lower than it; the trunk (to x = 0.19 m) is clear of it.
    let (mut probe, pose) = standing_on(&TerrainCourse::flat(), [0.0, 0.0], 0.0);
    for _ in 0..100 {
        probe.step(&pose);
    }
    let settled_height = probe.state().base_position_m[2];
    let settled_joints = probe.state().joint_pos_rad;
    let bottom = settled_height + 0.055 - 0.02;
    let course = TerrainCourse {
        colliders: vec![
            TerrainCollider::flat_ground(),
            box_between([0.24, -0.5, bottom], [0.6, 0.5, bottom + 0.1]),
        ],
        ..TerrainCourse::flat()
    };
    let mut world = world_on(&course);
    world.reset([0.0, 0.0, settled_height - 0.03], 0.0, &settled_joints);
    let mut touched = [false; 6];
    let mut head_force_z = 0.0_f32;
    for _ in 0..50 {
        world.step(&pose);
        let state = world.state();
        for (flag, now) in touched.iter_mut().zip(state.body_collisions) {
            *flag |= now;
        }
        head_force_z = head_force_z.min(state.body_contact_force_world_n[0][2]);
    }
    assert!(touched[0], "head never touched: {touched:?}");
    assert!(
        !touched[1] && !touched[2..].iter().any(|t| *t),
        "{touched:?}"
    );
    assert!(
        head_force_z < -1.0,
        "the ceiling pushes the head down: {head_force_z} N"
    );
}
