//! The single-thread environment benchmark (issue 3): policy steps per second of a batch,
//! including physics, observations, rewards, resets and command sampling.

use super::batch::BatchedEnv;
use super::scan::ScanPattern;
use crate::sim::{Go2World, RobotDescription};
use crate::terrain::{LevelScale, TerrainCourse, TerrainKind};
use common::config::{PrivilegedView, RewardConfig, SimConfig, TerrainPreset};
use common::layout::{NUM_JOINTS, SCAN_HALF_DIM};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::time::Instant;

/// Environment steps (one env, one policy step) per wall-clock second of a
/// [`BatchedEnv`] of `num_envs` embedded Go2s on flat ground, one thread, default configs,
/// for `policy_steps` batch steps under random actions drawn N(0, 1) (the policy's initial
/// action std, SPEC §4). Construction and the first reset are not timed; auto-resets are.
/// Returns 0 if the batch cannot be built (the default configuration always can).
pub fn env_steps_per_s(num_envs: usize, policy_steps: usize, seed: u64) -> f64 {
    let sim_config = SimConfig {
        threads: 1,
        ..SimConfig::default()
    };
    steps_per_s_with(&sim_config, num_envs, policy_steps, seed)
}

/// [`env_steps_per_s`] on the full crawl mix: `sim.terrain = "crawl_mix"` (Table II courses
/// by proportion, levels spread uniformly over all 10, a new course and world at every
/// reset, polar scans every step), one thread. Domain randomization stays off, as in the
/// flat figure, so the two differ by the terrain and the scans only.
pub fn env_steps_per_s_crawl(num_envs: usize, policy_steps: usize, seed: u64) -> f64 {
    env_steps_per_s_crawl_view(
        num_envs,
        policy_steps,
        seed,
        PrivilegedView::PolarPointCloud,
    )
}

/// [`env_steps_per_s_crawl`] with `view` as the privileged view written every step: the
/// collection cost of the paper's variants (Fig. 5B; the Cartesian view casts the same
/// rays as the polar one and converts them, the elevation map casts none, the depth images
/// cast 1024 pixels' rays).
pub fn env_steps_per_s_crawl_view(
    num_envs: usize,
    policy_steps: usize,
    seed: u64,
    view: PrivilegedView,
) -> f64 {
    let sim_config = SimConfig {
        threads: 1,
        terrain: TerrainPreset::CrawlMix,
        curriculum_initial_max_level: 9,
        privileged_view: view,
        ..SimConfig::default()
    };
    steps_per_s_with(&sim_config, num_envs, policy_steps, seed)
}

/// Mean wall-clock time (µs) of one 1440-ray polar scan, over the hardest (level 9 of 10)
/// course of every Table II kind, from poses along each course (before, inside and after
/// its obstacle, base 0.25 m above the ground or 0.15 m in tunnels, slightly tilted), `repeats` scans per pose.
pub fn scan_us(repeats: usize, seed: u64) -> f64 {
    let robot = RobotDescription::go2();
    let pattern = ScanPattern::new();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut ground = [0.0; SCAN_HALF_DIM];
    let mut space = [0.0; SCAN_HALF_DIM];
    let mut elapsed_s = 0.0;
    let mut scans = 0usize;
    for (kind, _) in TerrainKind::CRAWL_MIX {
        let course = TerrainCourse::generate(kind, 9, LevelScale::table_ii(10), &mut rng);
        let Ok(world) = Go2World::new(&robot, &SimConfig::default(), &course.colliders) else {
            return 0.0;
        };
        let tilt = nalgebra::UnitQuaternion::from_euler_angles(0.05, -0.1, 0.3);
        let q = [tilt.i, tilt.j, tilt.k, tilt.w];
        for x in [0.0, 0.6, 1.2, 1.8, 2.4] {
            // Base 0.25 m above the ground, 0.15 m under tunnel ceilings (≥ 0.22 m high).
            let clearance = if kind.is_tunnel() { 0.15 } else { 0.25 };
            let origin = [x, 0.0, course.ground.height_m(x, 0.0) + clearance];
            let start = Instant::now();
            for _ in 0..repeats {
                pattern.polar_scan(&world, origin, q, &mut ground, &mut space);
                std::hint::black_box((&ground, &space));
            }
            elapsed_s += start.elapsed().as_secs_f64();
            scans += repeats;
        }
    }
    1e6 * elapsed_s / scans.max(1) as f64
}

fn steps_per_s_with(
    sim_config: &SimConfig,
    num_envs: usize,
    policy_steps: usize,
    seed: u64,
) -> f64 {
    let robot = RobotDescription::go2();
    let Ok(mut batch) =
        BatchedEnv::new(num_envs, sim_config, &RewardConfig::default(), &robot, seed)
    else {
        return 0.0;
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_ac71_0f5e_ed00);
    let standard_normal = Normal::new(0.0f32, 1.0).unwrap_or_else(|_| unreachable!());
    let mut actions = vec![0.0; num_envs * NUM_JOINTS];
    let start = Instant::now();
    for _ in 0..policy_steps {
        for action in &mut actions {
            *action = standard_normal.sample(&mut rng);
        }
        if batch.step(&actions).is_err() {
            return 0.0;
        }
    }
    let elapsed_s = start.elapsed().as_secs_f64();
    (num_envs * policy_steps) as f64 / elapsed_s.max(1e-9)
}
