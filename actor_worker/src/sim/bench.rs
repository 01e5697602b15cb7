//! The single-thread physics benchmark (issue 3): one robot on flat ground under random PD
//! targets around the default pose, counting physics substeps per wall-clock second.

use super::description::RobotDescription;
use super::terrain::TerrainCollider;
use super::world::Go2World;
use common::config::SimConfig;
use common::layout::{NUM_JOINTS, POLICY_DT_S, SUBSTEPS_PER_POLICY_STEP};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

/// Amplitude of the random joint targets around the default pose (rad), as in the MuJoCo
/// anchor measurement (home ± 0.3 rad).
pub const BENCH_TARGET_AMPLITUDE_RAD: f32 = 0.3;

/// Physics substeps per second of one Go2 world on flat ground, one thread, default
/// [`SimConfig`], targets redrawn uniformly in default ± 0.3 rad every policy step.
/// Simulates at least 10 s (`simulated_s` is raised to 10 if lower). The robot starts standing
/// at its home height; setup is not timed.
pub fn physics_steps_per_s(simulated_s: f32, seed: u64) -> f64 {
    physics_steps_per_s_with(&SimConfig::default(), simulated_s, seed)
}

/// [`physics_steps_per_s`] with a given configuration (actuator model, solver iterations).
pub fn physics_steps_per_s_with(config: &SimConfig, simulated_s: f32, seed: u64) -> f64 {
    let robot = RobotDescription::go2();
    let Ok(mut world) = Go2World::new(&robot, config, &[TerrainCollider::flat_ground()]) else {
        return 0.0;
    };
    let default_pose = robot.default_joint_pos_rad();
    world.reset(
        [0.0, 0.0, robot.home_pose.base_height_m + 0.05],
        0.0,
        &default_pose,
    );
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let policy_steps = (simulated_s.max(10.0) / POLICY_DT_S).ceil() as usize;
    let mut targets = [0.0; NUM_JOINTS];
    let start = Instant::now();
    for _ in 0..policy_steps {
        for (target, default) in targets.iter_mut().zip(default_pose) {
            *target = default
                + rng.random_range(-BENCH_TARGET_AMPLITUDE_RAD..=BENCH_TARGET_AMPLITUDE_RAD);
        }
        world.step(&targets);
    }
    let elapsed_s = start.elapsed().as_secs_f64();
    (policy_steps * SUBSTEPS_PER_POLICY_STEP) as f64 / elapsed_s.max(1e-9)
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::ActuatorModel;

    #[test]
    fn benchmark_runs_both_actuator_models() {
        // Prints the rates (meaningful in release: `cargo test --release -p actor_worker
        // --lib sim::bench -- --nocapture`); a failed world build would report 0.
        for actuator in [ActuatorModel::ExplicitTorque, ActuatorModel::ImplicitMotor] {
            let config = SimConfig {
                actuator,
                ..SimConfig::default()
            };
            let rate = physics_steps_per_s_with(&config, 10.0, 1);
            println!("physics_steps_per_s {actuator:?}: {rate:.0}");
            assert!(rate.is_finite() && rate > 100.0, "{actuator:?}: {rate}");
        }
    }
}
