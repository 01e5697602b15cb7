//! Controller tests on synthetic robot states with a fake clock.

// Joint loops index several parallel arrays (targets, defaults, actions).
#![allow(clippy::needless_range_loop)]

use super::*;
use crate::safety::{DampingCause, SafetyEventKind};
use crate::weights::testing::verified;
use common::layout::POLICY_DT_S;

const STATE_DT_S: f64 = 0.005;

fn config() -> DeployConfig {
    DeployConfig::default()
}

fn standing() -> RobotLowState {
    RobotLowState {
        joint_pos_rad: config().default_joint_pos_rad,
        joint_vel_rad_s: [0.0; NUM_JOINTS],
        imu_quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
        imu_gyroscope_rad_s: [0.0; 3],
    }
}

/// Runs 200 Hz ticks with `state` from `from_s` for `duration_s`; returns the outputs.
fn run(
    controller: &mut Controller,
    from_s: f64,
    duration_s: f64,
    state: &RobotLowState,
) -> Vec<LowCommandOut> {
    let ticks = (duration_s / STATE_DT_S).round() as usize;
    (0..ticks)
        .map(|i| {
            controller.tick(
                from_s + i as f64 * STATE_DT_S,
                Some(state),
                VelocityCommand::ZERO,
            )
        })
        .collect()
}

/// A controller past its soft start (which ends at t = 2 s), in policy mode.
fn engaged(action_scale: f32) -> (Controller, f64) {
    let mut controller =
        Controller::new(config(), verified(3, action_scale, 1)).expect("controller");
    run(&mut controller, 0.0, 2.0, &standing());
    let out = controller.tick(2.0, Some(&standing()), VelocityCommand::ZERO);
    assert_eq!(out.mode, ControlMode::Policy);
    assert!(out.policy_step.is_some(), "first policy step on engagement");
    (controller, 2.0)
}

#[test]
fn projected_gravity_by_hand() {
    let level = standing();
    assert_eq!(level.projected_gravity(), [0.0, 0.0, -1.0]);
    // Pitched nose-down by 30° about y: gravity in the base frame is (sin 30°, 0, −cos 30°).
    let half = 15f32.to_radians();
    let pitched = RobotLowState {
        imu_quaternion_wxyz: [half.cos(), 0.0, half.sin(), 0.0],
        ..level
    };
    let g = pitched.projected_gravity();
    assert!(
        (g[0] - 0.5).abs() < 1e-6 && g[1].abs() < 1e-6 && (g[2] + 0.866_025_4).abs() < 1e-6,
        "{g:?}"
    );
    // Rolled by 90° about x (left side down): gravity along −y. A non-unit quaternion is normalised.
    let s = std::f32::consts::FRAC_1_SQRT_2 * 2.0;
    let rolled = RobotLowState {
        imu_quaternion_wxyz: [s, s, 0.0, 0.0],
        ..level
    };
    let g = rolled.projected_gravity();
    assert!(
        g[0].abs() < 1e-6 && (g[1] + 1.0).abs() < 1e-6 && g[2].abs() < 1e-6,
        "{g:?}"
    );
}

#[test]
fn proprioception_is_the_layout_by_hand() {
    let mut state = standing();
    state.imu_gyroscope_rad_s = [0.4, -0.8, 1.2];
    state.joint_pos_rad[0] += 0.2; // FR hip
    state.joint_vel_rad_s[11] = 2.0; // RL calf
    let mut last_action = [0.0; NUM_JOINTS];
    last_action[5] = -1.5;
    let mut out = [0.0; PROPRIO_DIM];
    write_proprioception(
        &state,
        &config().default_joint_pos_rad,
        &last_action,
        &mut out,
    );
    let mut expected = [0.0f32; PROPRIO_DIM];
    expected[..3].copy_from_slice(&[0.1, -0.2, 0.3]); // gyroscope × 0.25
    expected[5] = -1.0; // projected gravity z
    expected[6] = 0.2; // FR hip offset (−0.1 + 0.2 − (−0.1))
    expected[18 + 11] = 0.1; // RL calf velocity × 0.05
    expected[30 + 5] = -1.5; // last action of FL calf
    for (i, (a, b)) in out.iter().zip(&expected).enumerate() {
        assert!((a - b).abs() < 1e-6, "o_p[{i}] = {a}, expected {b}");
    }
}

#[test]
fn standing_with_a_zero_action_policy_targets_the_default_pose() {
    let (mut controller, start) = engaged(0.0);
    let outs = run(&mut controller, start + STATE_DT_S, 0.5, &standing());
    for out in &outs {
        assert_eq!(out.mode, ControlMode::Policy);
        for (joint, command) in out.joints.iter().enumerate() {
            assert_eq!(command.position_rad, config().default_joint_pos_rad[joint]);
            assert_eq!(
                (command.kp_n_m_per_rad, command.kd_n_m_s_per_rad),
                (20.0, 0.5)
            );
            assert_eq!((command.velocity_rad_s, command.torque_n_m), (0.0, 0.0));
        }
    }
    assert!(controller.take_events().iter().all(|e| !e.kind.is_fault()));
}

#[test]
fn policy_step_equals_a_direct_network_call() {
    let (mut controller, start) = engaged(1.0);
    let mut state = standing();
    state.imu_gyroscope_rad_s = [0.3, 0.0, -0.1];
    state.joint_vel_rad_s[1] = 1.0;
    let command = VelocityCommand {
        lin_vel_x_m_s: 0.5,
        lin_vel_y_m_s: 0.0,
        ang_vel_z_rad_s: 3.0,
    };
    let out = controller.tick(start + f64::from(POLICY_DT_S), Some(&state), command);
    let step = out.policy_step.expect("due");
    // Expected: o_p of `state` with the previous action; history = 4 frames of the first
    // (engagement) o_p then this one; command clamped to ω_z = 1 and scaled (2, 2, 0.25).
    let policy = verified(3, 1.0, 1);
    let mut workspace = PolicyWorkspace::new(policy.networks(), 1);
    let mut first = [0.0; PROPRIO_DIM];
    write_proprioception(
        &standing(),
        &config().default_joint_pos_rad,
        &[0.0; NUM_JOINTS],
        &mut first,
    );
    let (first_action, _) =
        policy
            .networks()
            .act_deterministic(&first.repeat(5), &first, &[0.0; 3], &mut workspace);
    let mut proprio = [0.0; PROPRIO_DIM];
    write_proprioception(
        &state,
        &config().default_joint_pos_rad,
        &first_action,
        &mut proprio,
    );
    let mut history = first.repeat(4);
    history.extend_from_slice(&proprio);
    let (action, estimate) =
        policy
            .networks()
            .act_deterministic(&history, &proprio, &[1.0, 0.0, 0.25], &mut workspace);
    assert_eq!(step.action, action);
    assert_eq!(step.estimate, estimate);
    assert_eq!(controller.history().as_slice(), history.as_slice());
    for joint in 0..NUM_JOINTS {
        assert_eq!(
            step.joint_targets_rad[joint],
            config().default_joint_pos_rad[joint] + 0.25 * action[joint]
        );
    }
}

#[test]
fn policy_runs_at_50_hz_by_the_clock_whatever_the_state_rate() {
    for (state_dt_s, jitter_s) in [(0.005, 0.001), (0.002, 0.0), (0.001, 0.0003)] {
        let (mut controller, start) = engaged(0.5);
        let mut steps = 0;
        let mut last_step_s = start;
        let mut i = 1;
        loop {
            // Deterministic jitter in ±jitter_s.
            let wobble = jitter_s * (((i * 7919) % 21) as f64 / 10.0 - 1.0);
            let time_s = start + i as f64 * state_dt_s + wobble;
            if time_s > start + 1.0 - 0.004 {
                break;
            }
            if controller
                .tick(time_s, Some(&standing()), VelocityCommand::ZERO)
                .policy_step
                .is_some()
            {
                // The schedule keeps its phase; a step may come up to the tolerance early, so
                // only the first gap after engagement is shorter.
                let gap = time_s - last_step_s;
                let slack = if steps == 0 { 0.0025 } else { 0.0 };
                assert!(
                    (gap - 0.02).abs() <= state_dt_s + 2.0 * jitter_s + slack + 1e-9,
                    "gap {gap} at {state_dt_s}"
                );
                last_step_s = time_s;
                steps += 1;
            }
            i += 1;
        }
        assert_eq!(
            steps, 49,
            "state period {state_dt_s}: steps in (2, 3) s after the first"
        );
    }
}

#[test]
fn watchdog_fires_after_50_ms_without_state() {
    let (mut controller, start) = engaged(0.5);
    let last_state_s = start + 0.1;
    run(&mut controller, start + STATE_DT_S, 0.1, &standing());
    controller.tick(last_state_s, Some(&standing()), VelocityCommand::ZERO);
    // The link ticks on a timer when no state comes.
    let out = controller.tick(last_state_s + 0.049, None, VelocityCommand::ZERO);
    assert_eq!(out.mode, ControlMode::Policy);
    let out = controller.tick(last_state_s + 0.051, None, VelocityCommand::ZERO);
    assert_eq!(out.mode, ControlMode::Damping(DampingCause::StaleState));
    for command in out.joints {
        assert_eq!(
            (
                command.kp_n_m_per_rad,
                command.kd_n_m_s_per_rad,
                command.torque_n_m
            ),
            (0.0, 1.0, 0.0)
        );
    }
    let events = controller.take_events();
    let stale = events
        .iter()
        .find(|e| matches!(e.kind, SafetyEventKind::StaleState { .. }))
        .expect("recorded");
    assert_eq!(stale.time_s, last_state_s + 0.051);
    assert!(
        matches!(stale.kind, SafetyEventKind::StaleState { age_s } if (age_s - 0.051).abs() < 1e-9)
    );
    // Damping latches when the state returns; a re-arm restarts with a soft start.
    let out = controller.tick(
        last_state_s + 0.06,
        Some(&standing()),
        VelocityCommand::ZERO,
    );
    assert_eq!(out.mode, ControlMode::Damping(DampingCause::StaleState));
    controller.rearm(last_state_s + 0.061).expect("rearm");
    let out = controller.tick(
        last_state_s + 0.065,
        Some(&standing()),
        VelocityCommand::ZERO,
    );
    assert_eq!(out.mode, ControlMode::SoftStart);
}

#[test]
fn soft_start_moves_from_the_measured_pose_to_the_default_pose() {
    let mut controller = Controller::new(config(), verified(3, 0.0, 1)).expect("controller");
    let before = controller.tick(0.0, None, VelocityCommand::ZERO);
    assert_eq!(before.mode, ControlMode::WaitingForState);
    assert!(before
        .joints
        .iter()
        .all(|c| c.kp_n_m_per_rad == 0.0 && c.kd_n_m_s_per_rad == 1.0));
    // Lying down: thighs 1.2, calves −2.6, hips 0.
    let mut lying = standing();
    for leg in 0..4 {
        lying.joint_pos_rad[3 * leg] = 0.0;
        lying.joint_pos_rad[3 * leg + 1] = 1.2;
        lying.joint_pos_rad[3 * leg + 2] = -2.6;
    }
    let start = 0.01;
    let first = controller.tick(start, Some(&lying), VelocityCommand::ZERO);
    assert_eq!(first.mode, ControlMode::SoftStart);
    assert_eq!(first.joints[1].position_rad, 1.2);
    assert_eq!(first.joints[1].kp_n_m_per_rad, 4.0, "0.2 × 20");
    // Halfway (1 s of 2): targets halfway, kp (0.2 + 0.8 × 0.5) × 20 = 12.
    run(
        &mut controller,
        start + STATE_DT_S,
        1.0 - STATE_DT_S,
        &lying,
    );
    let half = controller.tick(start + 1.0, Some(&lying), VelocityCommand::ZERO);
    let default = config().default_joint_pos_rad;
    for joint in 0..NUM_JOINTS {
        let expected = 0.5 * (lying.joint_pos_rad[joint] + default[joint]);
        assert!(
            (half.joints[joint].position_rad - expected).abs() < 1e-5,
            "joint {joint}"
        );
    }
    assert!((half.joints[0].kp_n_m_per_rad - 12.0).abs() < 1e-4);
    // At 2 s: the policy engages at the default pose (zero-action policy).
    run(
        &mut controller,
        start + 1.0 + STATE_DT_S,
        1.0 - STATE_DT_S,
        &standing(),
    );
    let done = controller.tick(start + 2.0, Some(&standing()), VelocityCommand::ZERO);
    assert_eq!(done.mode, ControlMode::Policy);
    for joint in 0..NUM_JOINTS {
        assert_eq!(done.joints[joint].position_rad, default[joint]);
        assert_eq!(done.joints[joint].kp_n_m_per_rad, 20.0);
    }
    let kinds: Vec<_> = controller
        .take_events()
        .into_iter()
        .map(|e| e.kind)
        .collect();
    assert_eq!(
        kinds,
        vec![
            SafetyEventKind::SoftStartBegun,
            SafetyEventKind::PolicyEngaged
        ]
    );
}

#[test]
fn emergency_stop_latches() {
    let (mut controller, start) = engaged(0.5);
    controller.engage_emergency_stop(start + 0.1);
    let outs = run(&mut controller, start + 0.1, 1.0, &standing());
    for out in outs {
        assert_eq!(out.mode, ControlMode::Damping(DampingCause::EmergencyStop));
        assert!(out.policy_step.is_none());
        assert!(out.joints.iter().all(|c| c.kp_n_m_per_rad == 0.0));
    }
    let events = controller.take_events();
    assert_eq!(
        events
            .iter()
            .filter(|e| e.kind == SafetyEventKind::EmergencyStop)
            .count(),
        1
    );
    assert_eq!(
        events
            .iter()
            .find(|e| e.kind == SafetyEventKind::EmergencyStop)
            .map(|e| e.time_s),
        Some(start + 0.1)
    );
    controller.rearm(start + 1.1).expect("rearm");
    assert_eq!(controller.mode(), ControlMode::SoftStart);
}

#[test]
fn a_non_finite_clock_trips_damping() {
    let (mut controller, start) = engaged(0.5);
    let out = controller.tick(f64::NAN, Some(&standing()), VelocityCommand::ZERO);
    assert_eq!(out.mode, ControlMode::Damping(DampingCause::InvalidClock));
    assert!(out
        .joints
        .iter()
        .all(|c| c.kp_n_m_per_rad == 0.0 && c.position_rad.is_finite()));
    let out = controller.tick(start + 0.1, Some(&standing()), VelocityCommand::ZERO);
    assert_eq!(
        out.mode,
        ControlMode::Damping(DampingCause::InvalidClock),
        "latched"
    );
}

#[test]
fn non_finite_actions_trip_damping() {
    // An actor output layer scaled to overflow f32: finite weights, infinite action.
    let (mut controller, start) = engaged(1.0);
    controller.set_policy(start, verified(3, 1e38, 2));
    let out = run(&mut controller, start + STATE_DT_S, 0.05, &standing());
    assert!(out
        .iter()
        .any(|o| o.mode == ControlMode::Damping(DampingCause::NonFiniteAction)));
    assert!(controller
        .take_events()
        .iter()
        .any(|e| e.kind == SafetyEventKind::NonFiniteAction));
}

#[test]
fn hot_swap_between_ticks_misses_no_policy_step() {
    let (mut controller, start) = engaged(0.5);
    let mut versions = Vec::new();
    for i in 1..=40 {
        let time_s = start + i as f64 * STATE_DT_S;
        if i == 20 {
            controller.set_policy(time_s - 0.001, verified(4, 0.5, 2));
        }
        if let Some(step) = controller
            .tick(time_s, Some(&standing()), VelocityCommand::ZERO)
            .policy_step
        {
            versions.push(step.policy_version);
        }
    }
    assert_eq!(
        versions,
        vec![1, 1, 1, 1, 2, 2, 2, 2, 2, 2],
        "a step every 4 ticks, v2 from tick 20 on"
    );
    assert!(controller.take_events().iter().any(|e| e.kind
        == SafetyEventKind::PolicySwapped {
            from_version: 1,
            to_version: 2
        }));
}

#[test]
fn replay_is_deterministic() {
    let run_once = || {
        let mut controller = Controller::new(config(), verified(5, 0.5, 1)).expect("controller");
        let mut outputs = Vec::new();
        for i in 0..600 {
            let mut state = standing();
            state.joint_pos_rad[4] += 0.05 * (i as f32 * 0.1).sin();
            state.imu_gyroscope_rad_s[2] = 0.1 * (i as f32 * 0.05).cos();
            let command = VelocityCommand {
                lin_vel_x_m_s: 0.5,
                ..VelocityCommand::ZERO
            };
            outputs.push(controller.tick(
                i as f64 * STATE_DT_S,
                (i % 7 != 3).then_some(&state),
                command,
            ));
        }
        outputs
    };
    assert_eq!(run_once(), run_once());
}

#[test]
fn wire_to_wire_through_the_controller() {
    use crate::unitree::{LowCmd, LowCmdExt, LowState, LowStateExt};
    // The robot side: a LowState_ payload of a standing Go2.
    let mut robot = LowState::default();
    robot.set_robot_low_state(&standing());
    robot.tick = 1;
    robot.update_crc();
    let payload = robot.to_cdr();
    // Deploy side: decode, tick, encode.
    let (mut controller, start) = engaged(0.0);
    let state = LowState::from_cdr(&payload)
        .expect("decode")
        .to_robot_low_state();
    let out = controller.tick(
        start + f64::from(POLICY_DT_S),
        Some(&state),
        VelocityCommand::ZERO,
    );
    let command_payload = LowCmd::from_joint_commands(&out.joints).to_cdr();
    // The robot side again: decode, check the CRC, read slot targets.
    let received = LowCmd::from_cdr(&command_payload).expect("decode");
    assert_eq!(received.verify_crc(), Ok(()));
    assert_eq!((received.head, received.level_flag), ([0xFE, 0xEF], 0xFF));
    for (joint, command) in received.joint_commands().iter().enumerate() {
        assert_eq!(command.position_rad, config().default_joint_pos_rad[joint]);
        assert_eq!(
            (command.kp_n_m_per_rad, command.kd_n_m_s_per_rad),
            (20.0, 0.5)
        );
    }
}
