//! The policies shipped under `models/` still do what their cards say, on the simulator of this
//! checkout: a change to the physics, the observation layout or the networks' file format that
//! breaks a shipped policy fails here rather than on a user's robot.

use actor_worker::offline::eval::{run_eval, EvalDirection, EvalOptions, EvalTerrain};
use actor_worker::sim::RobotDescription;
use common::config::RunConfig;
use common::nn::PolicyNetworks;
use std::path::{Path, PathBuf};

fn model_dir(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("models")
        .join(name)
}

/// A shipped model's config, acting networks and robot, as its card's commands load them.
fn load_model(name: &str) -> (RunConfig, PolicyNetworks, RobotDescription) {
    let dir = model_dir(name);
    let config = RunConfig::load(&dir.join("config.toml")).expect("the card's config loads");
    let bytes = std::fs::read(dir.join("policy.safetensors")).expect("the shipped policy");
    let networks = PolicyNetworks::from_safetensors(&bytes).expect("policy file parses");
    let robot = RobotDescription::from_config(&config.sim).expect("robot");
    (config, networks, robot)
}

/// Every cell asked passes with at least 75 % (the cards claim 95–100 %: a few robots on one
/// seed leave room for one failure in eight).
fn assert_every_cell_passes(report: &actor_worker::offline::eval::EvalReport) {
    for cell in &report.cells {
        assert!(
            cell.success_mean >= 0.75,
            "{:?} {:?}: success {} (card: 95–100 %)",
            cell.terrain,
            cell.direction,
            cell.success_mean
        );
    }
}

/// The flat walker's card claims 100 % forward and backward through the 0.40 m flat tunnel
/// (relative height 2.0) at 0.5 m/s. A few robots on one seed must still nearly all pass;
/// the sideways directions, which the card says it cannot do, are not asked.
#[test]
fn the_shipped_flat_walker_walks_forward_and_backward_through_the_high_tunnel() {
    let (config, networks, robot) = load_model("flat-walker");
    let options = EvalOptions {
        robots: 8,
        seeds: 1,
        first_seed: 11,
        duration_s: 12.0,
        speed_m_s: 0.5,
        terrains: vec![(EvalTerrain::FlatTunnel, vec![2.0])],
        directions: vec![EvalDirection::Forward, EvalDirection::Backward],
        sample_actions: false,
    };
    let report = run_eval(&networks, &config, &robot, &options, |_, _| {}).expect("eval");
    assert_every_cell_passes(&report);
}

/// The two-core crawl policy's card claims 100 % in all four directions through the 0.30 m
/// flat tunnel (relative height 1.5) and 95–100 % through the 0.25 m one (1.25), at 0.5 m/s.
/// A few robots on one seed must still nearly all pass, forward, backward and both sides
/// first.
#[test]
fn the_shipped_crawl_policy_crawls_through_the_low_tunnels_in_all_four_directions() {
    let (config, networks, robot) = load_model("crawl-two-core");
    let options = EvalOptions {
        robots: 8,
        seeds: 1,
        first_seed: 11,
        duration_s: 20.0,
        speed_m_s: 0.5,
        terrains: vec![(EvalTerrain::FlatTunnel, vec![1.5, 1.25])],
        directions: EvalDirection::ALL.to_vec(),
        sample_actions: false,
    };
    let report = run_eval(&networks, &config, &robot, &options, |_, _| {}).expect("eval");
    assert_eq!(report.cells.len(), 8);
    assert_every_cell_passes(&report);
}
