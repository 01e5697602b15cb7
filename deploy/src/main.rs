//! `deploy`: run the policy on a Go2 (or the simulated one) over Zenoh, and manage the
//! signing keys of its weights.
//!
//! - `deploy run --config deploy.toml [--weights policy.signed] [--duration-s S]`
//! - `deploy sign --key-seed-hex HEX --version N --in policy.safetensors --out policy.signed`
//! - `deploy keygen`: a fresh signing seed and its public key (for the deploy config).
//! - `deploy bench [--json]`: one tick's inference cost and the control loop's timing
//!   against `actor_worker sim-robot`.

use anyhow::Context;
use clap::{Parser, Subcommand};
use deploy::run::{run, DeployOptions, DeployRunConfig};
use deploy::weights::WeightsSigningKey;
use rand::TryRngCore;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

#[derive(Parser)]
#[command(name = "deploy", about = "PPL-rs deployment on a Go2 over Zenoh")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Runs the controller against the robot's keys until Ctrl-C.
    Run {
        /// The deploy config (bus, robot, network, deploy sections).
        #[arg(long)]
        config: PathBuf,
        /// A signed weights file to start with; otherwise waits for weights on the bus.
        #[arg(long)]
        weights: Option<PathBuf>,
        /// Stop after this many seconds.
        #[arg(long)]
        duration_s: Option<f64>,
    },
    /// Signs a safetensors policy file as a given version.
    Sign {
        /// The 32-byte signing seed, 64 hex digits (keep it secret).
        #[arg(long)]
        key_seed_hex: String,
        /// Policy version to sign as (must grow from one release to the next); default the
        /// version the file carries (`learner export` writes it).
        #[arg(long)]
        version: Option<u64>,
        /// The policy networks (safetensors).
        #[arg(long = "in")]
        input: PathBuf,
        /// The signed envelope to write.
        #[arg(long = "out")]
        output: PathBuf,
    },
    /// Prints a fresh signing seed (secret) and its public key (for the deploy config).
    Keygen,
    /// Times one control tick (estimator + actor, one core) and the control loop against the
    /// simulated Go2; the last line of output is one JSON object with `--json`.
    Bench {
        /// Print the figures as one JSON object on the last line.
        #[arg(long)]
        json: bool,
        /// Network layout to time: `paper` (SPEC §4) or `default` (the flat preset).
        #[arg(long, default_value = "paper")]
        network: String,
        /// Policy steps timed for the inference figures.
        #[arg(long, default_value_t = 20_000)]
        policy_steps: usize,
        /// Seconds of policy control measured against sim-robot (0 skips the loop bench).
        #[arg(long, default_value_t = 20.0)]
        loop_s: f64,
        /// The `actor_worker` executable that runs `sim-robot`; default: beside this one
        /// (build it with `cargo build --release -p actor_worker`).
        #[arg(long)]
        sim_robot: Option<PathBuf>,
    },
}

fn parse_seed(hex: &str) -> anyhow::Result<[u8; 32]> {
    let hex = hex.trim();
    anyhow::ensure!(
        hex.len() == 64 && hex.is_ascii(),
        "the key seed must be 64 hex digits"
    );
    let mut seed = [0u8; 32];
    for (i, byte) in seed.iter_mut().enumerate() {
        *byte = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16)
            .context("the key seed must be 64 hex digits")?;
    }
    Ok(seed)
}

fn bench(
    json: bool,
    network: &str,
    policy_steps: usize,
    loop_s: f64,
    sim_robot: Option<PathBuf>,
) -> anyhow::Result<()> {
    use deploy::bench;
    let layout = bench::bench_layout(network)?;
    let inference = bench::bench_inference(&layout, 1_000, policy_steps)?;
    println!(
        "inference ({network} networks, one tick, one core): p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs over {} policy steps",
        inference.p50_us, inference.p99_us, inference.max_us, inference.samples
    );
    let mut figures = serde_json::json!({
        "network": network,
        "inference_us_p50": inference.p50_us,
        "inference_us_p99": inference.p99_us,
        "inference_us_max": inference.max_us,
        "inference_policy_steps": inference.samples,
    });
    if loop_s > 0.0 {
        let executable = sim_robot
            .or_else(bench::default_sim_robot_executable)
            .context(
                "no actor_worker executable beside deploy: build it with \
                 `cargo build --release -p actor_worker`, or pass --sim-robot PATH \
                 (or --loop-s 0 to skip the control-loop bench)",
            )?;
        let control = bench::bench_control_loop(&layout, &executable, loop_s)?;
        println!(
            "control loop against sim-robot: period {:.3} ms mean, jitter p50 {:.0} µs p99 {:.0} µs max {:.0} µs, state→command p50 {:.0} µs p99 {:.0} µs, {} policy steps, {} missed",
            control.control_period_ms_mean,
            control.control_jitter.p50_us,
            control.control_jitter.p99_us,
            control.control_jitter.max_us,
            control.state_to_command.p50_us,
            control.state_to_command.p99_us,
            control.policy_steps,
            control.missed_policy_steps
        );
        let extra = serde_json::json!({
            "control_period_ms_mean": control.control_period_ms_mean,
            "control_jitter_us_p50": control.control_jitter.p50_us,
            "control_jitter_us_p99": control.control_jitter.p99_us,
            "control_jitter_us_max": control.control_jitter.max_us,
            "state_to_command_us_p50": control.state_to_command.p50_us,
            "state_to_command_us_p99": control.state_to_command.p99_us,
            "loop_policy_steps": control.policy_steps,
            "loop_missed_policy_steps": control.missed_policy_steps,
        });
        if let (Some(all), Some(extra)) = (figures.as_object_mut(), extra.as_object()) {
            all.extend(extra.clone());
        }
    }
    if json {
        println!("{figures}");
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    common::cli::init_tracing();
    match Cli::parse().command {
        Command::Run {
            config,
            weights,
            duration_s,
        } => {
            let config = DeployRunConfig::load(&config)?;
            let initial_weights = weights
                .map(|path| {
                    std::fs::read(&path).with_context(|| format!("reading {}", path.display()))
                })
                .transpose()?;
            let stop = Arc::new(AtomicBool::new(false));
            let handler_stop = Arc::clone(&stop);
            ctrlc::set_handler(move || handler_stop.store(true, Ordering::Relaxed))
                .context("installing the Ctrl-C handler")?;
            let report = run(DeployOptions {
                config,
                initial_weights,
                duration_s,
                stop,
            })?;
            println!(
                "ticks {} (without state {}), policy steps {}, LowCmd_ {}, weights accepted {} refused {}, final mode {:?}",
                report.ticks,
                report.ticks_without_state,
                report.policy_steps,
                report.link.low_cmds_published,
                report.weights_accepted,
                report.weights_refused.len(),
                report.final_mode
            );
        }
        Command::Sign {
            key_seed_hex,
            version,
            input,
            output,
        } => {
            let key = WeightsSigningKey::from_seed(&parse_seed(&key_seed_hex)?);
            let safetensors =
                std::fs::read(&input).with_context(|| format!("reading {}", input.display()))?;
            // Refuse to sign something deploy would not load.
            let (_, metadata) =
                common::nn::PolicyNetworks::from_safetensors_with_metadata(&safetensors)
                    .with_context(|| {
                        format!("{} is not a policy safetensors file", input.display())
                    })?;
            let provenance = common::nn::PolicyProvenance::from_metadata(&metadata)
                .with_context(|| format!("the provenance in {}", input.display()))?;
            let contract = common::nn::PolicyContract::from_metadata(&metadata)
                .with_context(|| format!("the deployment contract in {}", input.display()))?;
            let version = match (version, &provenance) {
                (Some(version), _) => version,
                (None, Some(provenance)) => provenance.policy_version,
                (None, None) => anyhow::bail!(
                    "{} carries no policy version: pass --version",
                    input.display()
                ),
            };
            match (&contract, &provenance) {
                (Some(contract), Some(provenance)) => println!(
                    "policy version {} of run {} (config crc32 {}): trained with kp {} N·m/rad, kd {} N·m·s/rad, action scale {}, layout {}",
                    provenance.policy_version,
                    provenance.run_id,
                    provenance.config_crc32,
                    contract.kp_n_m_per_rad,
                    contract.kd_n_m_s_per_rad,
                    contract.action_scale,
                    contract.observation_layout
                ),
                _ => println!(
                    "{} carries no deployment contract: deploy runs it under its own [deploy] settings",
                    input.display()
                ),
            }
            let envelope = key.sign(version, safetensors).to_bytes();
            std::fs::write(&output, envelope)
                .with_context(|| format!("writing {}", output.display()))?;
            println!(
                "signed version {version} with key {} into {}",
                key.verifying_key().fingerprint(),
                output.display()
            );
        }
        Command::Bench {
            json,
            network,
            policy_steps,
            loop_s,
            sim_robot,
        } => bench(json, &network, policy_steps, loop_s, sim_robot)?,
        Command::Keygen => {
            let mut seed = [0u8; 32];
            rand::rngs::OsRng
                .try_fill_bytes(&mut seed)
                .context("reading the operating system's random source")?;
            let key = WeightsSigningKey::from_seed(&seed);
            let seed_hex: String = seed.iter().map(|b| format!("{b:02x}")).collect();
            println!("signing seed (secret): {seed_hex}");
            println!(
                "public key (deploy.trusted_weights_public_keys): {}",
                key.verifying_key().to_hex()
            );
        }
    }
    Ok(())
}
