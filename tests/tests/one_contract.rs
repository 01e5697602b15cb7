//! One observation contract from simulator to robot (issue 20): the o_p that the deployed
//! controller builds from the Go2's `LowState_` equals, to float rounding, the o_p that the
//! training environments build from the same simulated state. The state comes from the
//! simulated Go2 of `actor_worker sim-robot` thrown over by stiff targets, so that every term
//! (tilt, body rates, joint motion) is far from zero, and it reaches deploy as a real Go2's
//! does: a `LowState_` encoded to CDR and decoded.

use actor_worker::env::{write_proprioception, BaseFrameMotion};
use actor_worker::sim::RobotDescription;
use actor_worker::sim_robot::SimulatedGo2;
use common::config::SimConfig;
use common::layout::{NUM_JOINTS, PROPRIO_DIM};
use deploy::robot_io::JointCommand;
use deploy::unitree::{LowCmd, LowCmdExt, LowState, LowStateExt};

#[test]
fn the_controller_and_the_training_environment_read_the_same_proprioception() {
    let robot = RobotDescription::go2();
    let mut go2 = SimulatedGo2::new(&robot, &SimConfig::default()).expect("the simulated Go2");
    let default_pose = robot.default_joint_pos_rad();
    // Stiff targets far from the pose on one side: the robot throws itself over.
    let joints: [JointCommand; NUM_JOINTS] = std::array::from_fn(|j| JointCommand {
        position_rad: default_pose[j] + if j < 6 { 0.6 } else { -0.4 },
        velocity_rad_s: 0.0,
        kp_n_m_per_rad: 40.0,
        kd_n_m_s_per_rad: 0.5,
        torque_n_m: 0.0,
    });
    go2.receive_low_cmd(&LowCmd::from_joint_commands(&joints).to_cdr())
        .expect("a valid LowCmd_");
    let last_action: [f32; NUM_JOINTS] = std::array::from_fn(|j| 0.1 * j as f32 - 0.5);
    let mut compared = 0;
    for substep in 1..=120 {
        go2.step();
        if substep % 20 != 0 {
            continue;
        }
        let state = go2.world().state();
        let motion = BaseFrameMotion::from_state(state);
        let mut in_training = [0.0; PROPRIO_DIM];
        write_proprioception(
            state,
            &motion,
            &default_pose,
            &last_action,
            &mut in_training,
        );
        let received = LowState::from_cdr(&go2.low_state().to_cdr())
            .expect("a LowState_ that decodes")
            .to_robot_low_state();
        let mut on_the_robot = [0.0; PROPRIO_DIM];
        deploy::controller::write_proprioception(
            &received,
            &default_pose,
            &last_action,
            &mut on_the_robot,
        );
        for (i, (sim, robot)) in in_training.iter().zip(&on_the_robot).enumerate() {
            assert!(
                (sim - robot).abs() <= 1e-5 * sim.abs().max(1.0),
                "o_p[{i}] at substep {substep}: training {sim}, deploy {robot}"
            );
        }
        // Not a trivial state: the base rotates, tilts and the joints move.
        let moving = in_training[..3].iter().any(|w| w.abs() > 1e-3)
            && in_training[3..5].iter().any(|g| g.abs() > 1e-3)
            && in_training[18..30].iter().any(|v| v.abs() > 1e-3);
        if moving {
            compared += 1;
        }
    }
    assert!(
        compared >= 3,
        "the robot barely moved: {compared} informative comparisons"
    );
}
