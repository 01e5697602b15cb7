//! The `actor_worker` command line: argument parsing and dispatch, nothing else.

use crate::worker::{self, WorkerOptions};
use clap::{Args, Parser, Subcommand};
use common::config::RunConfig;
use std::path::PathBuf;
use std::process::ExitCode;

/// PPL-rs rollout worker: simulates Go2 environments and feeds a learner over Zenoh.
#[derive(Debug, Parser)]
#[command(name = "actor_worker", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a rollout worker for a learner's run.
    Work(WorkArgs),
    /// Benchmark the simulator; `--json` prints one JSON object as the last line.
    Bench {
        /// Print the figures as one JSON object (last line).
        #[arg(long)]
        json: bool,
    },
    /// A simulated Go2 on the Unitree low-level messages: publishes `LowState_` at 200 Hz and
    /// applies `LowCmd_` as the Go2 motor drivers do (the sim-in-the-loop target of deploy).
    SimRobot(SimRobotArgs),
}

/// Arguments of `sim-robot`.
#[derive(Debug, Clone, Args)]
pub struct SimRobotArgs {
    #[command(flatten)]
    /// The `[bus]` and `[sim]` sections are used.
    pub config: ConfigArgs,
    /// Robot name in the deploy keys (`ppl/deploy/<robot>/…`).
    #[arg(long, default_value = "go2")]
    pub robot: String,
    /// Scope prefix of the DDS-bridge keys (`<scope>/rt/lowstate`); empty for none.
    #[arg(long, default_value = "")]
    pub scope: String,
    /// Extra endpoints to connect to (deploy's), e.g. `tcp/127.0.0.1:7447`.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Stop after this many seconds.
    #[arg(long)]
    pub duration_s: Option<f64>,
}

fn sim_robot(args: SimRobotArgs) -> anyhow::Result<()> {
    let config = args.config.resolve()?;
    let keys = common::keys::RobotKeys::new(&args.robot, &args.scope)?;
    let mut bus = config.bus.clone();
    bus.connect.extend(args.connect);
    let mut options = crate::sim_robot::SimRobotOptions::new(bus, keys);
    options.sim = config.sim;
    options.duration_s = args.duration_s;
    let flag = std::sync::Arc::clone(&options.stop);
    let _ = ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::SeqCst));
    let counters = crate::sim_robot::run(options)?;
    tracing::info!(?counters, "simulated Go2 stopped");
    Ok(())
}

/// The run's configuration: a file plus single-key overrides.
#[derive(Debug, Clone, Args)]
pub struct ConfigArgs {
    /// Run configuration (TOML); defaults to the shipped `config/default.toml`.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one key, `section.key=value` (repeatable), e.g. `--set ppo.learning_rate=3e-4`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

impl ConfigArgs {
    /// Loads the file (or the defaults) and applies the overrides.
    ///
    /// # Errors
    /// When the file cannot be read or parsed, or an override names an unknown key.
    pub fn resolve(&self) -> anyhow::Result<RunConfig> {
        let mut config = match &self.config {
            Some(path) => RunConfig::load(path)?,
            None => RunConfig::default(),
        };
        for assignment in &self.overrides {
            config.apply_override(assignment)?;
        }
        Ok(config)
    }
}

/// Arguments of `work`.
#[derive(Debug, Clone, Args)]
pub struct WorkArgs {
    #[command(flatten)]
    /// The run configuration (must match the learner's: same run name, network, sim).
    pub config: ConfigArgs,
    /// Extra endpoints to connect to (the learner's or a router's), e.g. `tcp/10.0.0.2:7447`.
    #[arg(long)]
    pub connect: Vec<String>,
    /// This worker's id, unique in the run; default: derived from the host and process id.
    #[arg(long)]
    pub worker_id: Option<u32>,
    /// Exit after publishing this many chunks (tests, smoke runs).
    #[arg(long)]
    pub max_chunks: Option<u64>,
    /// Stop when the process that started this worker exits (what `train --local` asks).
    #[arg(long)]
    pub exit_with_parent: bool,
}

/// Runs `work`.
///
/// # Errors
/// Configuration or bus errors; a worker never fails on a bad message, it counts it.
pub fn work(args: WorkArgs) -> anyhow::Result<()> {
    let config = args.config.resolve()?;
    let worker_id = args.worker_id.unwrap_or_else(worker::default_worker_id);
    let summary = worker::run(WorkerOptions {
        config,
        worker_id,
        connect: args.connect,
        max_chunks: args.max_chunks,
        exit_with_parent: args.exit_with_parent,
    })?;
    tracing::info!(?summary, "worker stopped");
    Ok(())
}

/// Parses the command line and runs the command; errors are printed with their causes.
pub fn main() -> ExitCode {
    init_tracing();
    let result = match Cli::parse().command {
        Command::Work(args) => work(args),
        Command::Bench { json } => crate::bench::run(json),
        Command::SimRobot(args) => sim_robot(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::FAILURE
        }
    }
}

/// Logs to stderr, `RUST_LOG` filtering (default `info`, Zenoh at `warn`).
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_target(false)
        .try_init();
}
