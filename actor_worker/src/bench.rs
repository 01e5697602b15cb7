//! `actor_worker bench`: the simulator's speed figures (issue 3 §6), printed as a table and,
//! with `--json`, as one JSON object on the last line.

use common::config::{ActuatorModel, SimConfig};

/// Simulated seconds of the physics benchmark (≥ 10 s, issue 3).
const PHYSICS_SIMULATED_S: f32 = 20.0;
/// Environments and policy steps of the environment benchmark.
const ENV_BENCH_ENVS: usize = 64;
const ENV_BENCH_POLICY_STEPS: usize = 200;
/// Scans per pose of the scan benchmark (7 courses × 5 poses).
const SCAN_BENCH_REPEATS: usize = 200;

/// Runs every benchmark and prints the figures.
///
/// # Errors
/// Never at present; the signature leaves room for benchmarks that build worlds from files.
pub fn run(json: bool) -> anyhow::Result<()> {
    let seed = 7;
    // On stderr: the table and the JSON line on stdout stay as they are.
    let progress = common::cli::Progress::new("bench: figures", 5);
    let explicit = physics_steps_per_s_for(ActuatorModel::ExplicitTorque, seed);
    progress.set(1);
    let implicit = physics_steps_per_s_for(ActuatorModel::ImplicitMotor, seed);
    progress.set(2);
    let env_steps = crate::env::env_steps_per_s(ENV_BENCH_ENVS, ENV_BENCH_POLICY_STEPS, seed);
    progress.set(3);
    let scan_us = crate::env::scan_us(SCAN_BENCH_REPEATS, seed);
    progress.set(4);
    let crawl_steps =
        crate::env::env_steps_per_s_crawl(ENV_BENCH_ENVS, ENV_BENCH_POLICY_STEPS, seed);
    progress.set(5);
    progress.finish();
    let rows = [
        (
            "physics_steps_per_s",
            explicit,
            "1 thread, 1 Go2, flat, random PD targets, explicit torque",
        ),
        (
            "physics_steps_per_s_implicit_motor",
            implicit,
            "same, rapier force-based motor PD",
        ),
        (
            "env_steps_per_s",
            env_steps,
            "1 thread, 64 envs, policy steps incl. observations and rewards",
        ),
        (
            "scan_us",
            scan_us,
            "one 1440-ray polar scan, hardest course of each Table II kind (µs)",
        ),
        (
            "env_steps_per_s_crawl",
            crawl_steps,
            "1 thread, 64 envs, crawl mix (levels 0-9) + curriculum + polar scans",
        ),
    ];
    println!("{:<38} {:>12}  what", "figure", "value");
    for (name, value, what) in rows {
        println!("{name:<38} {value:>12.0}  {what}");
    }
    if json {
        let object: serde_json::Map<String, serde_json::Value> = rows
            .iter()
            .map(|(name, value, _)| ((*name).to_owned(), serde_json::json!(value.round())))
            .collect();
        println!("{}", serde_json::Value::Object(object));
    }
    Ok(())
}

fn physics_steps_per_s_for(actuator: ActuatorModel, seed: u64) -> f64 {
    let config = SimConfig {
        actuator,
        ..SimConfig::default()
    };
    crate::sim::physics_steps_per_s_with(&config, PHYSICS_SIMULATED_S, seed)
}
