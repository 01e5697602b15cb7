//! The `learner` command line: argument parsing and dispatch, nothing else.

use crate::train::{self, TrainOptions};
use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use common::cli::ConfigArgs;
use std::process::ExitCode;

/// PPL-rs learner: PPO plus the PPL-Net estimator losses, over Zenoh.
#[derive(Debug, Parser)]
#[command(name = "learner", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Train a policy. With --local, also start the rollout workers on this machine.
    Train(TrainArgs),
    /// Benchmark the network math; `--json` prints one JSON object as the last line.
    Bench {
        /// Print the figures as one JSON object (last line).
        #[arg(long)]
        json: bool,
        /// Benchmark the bus instead: trajectory throughput and weights latency with the
        /// real messages and links, two workers on loopback TCP.
        #[arg(long)]
        transport: bool,
        /// Seconds of trajectory publishing per chunk kind (with `--transport`).
        #[arg(long, default_value_t = 10.0)]
        transport_s: f64,
        /// Benchmark the paper's variants instead (Fig. 5B): per variant, the
        /// collection time of one crawl batch on one worker core and the learning time of
        /// one update of it at paper sizes.
        #[arg(long, conflicts_with = "transport")]
        variants: bool,
    },
    /// Run one rollout worker in this process (what `train --local` starts).
    #[command(hide = true)]
    Worker(actor_worker::cli::WorkArgs),
    /// Write the acting networks (estimator + actor) of a run's checkpoint as safetensors.
    Export {
        #[command(flatten)]
        config: ConfigArgs,
        /// Run name; overrides `run.name`.
        #[arg(long)]
        run_name: Option<String>,
        /// Where to write the policy.
        #[arg(long)]
        out: std::path::PathBuf,
        /// `safetensors` (the acting networks, for workers, deploy and PyTorch) or `onnx`
        /// (the deployed graph: history, proprio and command in; action mean, estimate and
        /// joint targets out).
        #[arg(long, value_enum, default_value_t = crate::train::ExportFormat::Safetensors)]
        format: crate::train::ExportFormat,
    },
    /// Draw PNG training plots from a run's MCAP log (`<run dir>/train.mcap`).
    Plot {
        /// The run's folder, e.g. `runs/local`.
        run_dir: std::path::PathBuf,
        /// Where to write the PNGs; default `<run dir>/plots`.
        #[arg(long)]
        out: Option<std::path::PathBuf>,
    },
    /// Estimator diagnostics (paper Fig. 6) of a run's latest checkpoint: collision states,
    /// ‖ẑ‖/‖z_l‖, cos(ẑ, z_l) and t-SNE over a scripted five-terrain course.
    Diagnose(crate::diagnose::DiagnoseArgs),
    /// Run a Zenoh router (what `zenohd` does) for a cluster.
    Router {
        /// Endpoint to listen on (plain TCP, multicast scouting off).
        #[arg(long, default_value = "tcp/0.0.0.0:7447")]
        listen: String,
        /// A Zenoh JSON5 router configuration instead (TLS, access control: see
        /// `ops/router-tls.json5`); `--listen` is then ignored.
        #[arg(long, conflicts_with = "listen")]
        zenoh_config: Option<std::path::PathBuf>,
    },
}

#[derive(Debug, Args)]
struct TrainArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Start the workers here too (Zenoh peers on loopback, sized for two cores).
    #[arg(long)]
    local: bool,
    /// Run name (the key prefix and the folder under runs/); overrides `run.name`.
    #[arg(long)]
    run_name: Option<String>,
    /// Stop after this many iterations.
    #[arg(long)]
    max_iterations: Option<u64>,
    /// Stop after this many minutes of wall time.
    #[arg(long)]
    max_minutes: Option<f64>,
    /// Continue from the run's latest checkpoint.
    #[arg(long)]
    resume: bool,
    /// Start from the networks of another run's latest checkpoint (its folder, e.g.
    /// `runs/flat`; same `[network]` shapes): fresh optimiser, iteration 0.
    #[arg(long)]
    init_from: Option<std::path::PathBuf>,
    /// With --init-from: take only the acting networks (estimator, decoder, actor, log σ)
    /// and the normaliser; the scan encoders, the feature encoder and the critic start
    /// fresh. Runs of different `sim.privileged_view` (the paper's variants) then start
    /// alike from one walker.
    #[arg(long, requires = "init_from")]
    init_acting_only: bool,
    /// Worker processes to start with --local; overrides `bus.local_workers`.
    #[arg(long)]
    workers: Option<usize>,
    /// Also serve the training log's channels on a Foxglove WebSocket at HOST:PORT (e.g.
    /// 127.0.0.1:8765) while the run goes; off by default.
    #[arg(long, value_name = "HOST:PORT")]
    live_view: Option<String>,
}

/// Parses the command line and runs the command; errors are printed with their causes.
pub fn main() -> ExitCode {
    common::cli::init_tracing();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Train(args) => {
            let mut config = args.config.resolve()?;
            if let Some(name) = args.run_name {
                config.apply_override(&format!("run.name=\"{name}\""))?;
            }
            if let Some(workers) = args.workers {
                config.apply_override(&format!("bus.local_workers={workers}"))?;
            }
            train::run(TrainOptions {
                config,
                local: args.local,
                max_iterations: args.max_iterations,
                max_minutes: args.max_minutes,
                resume: args.resume,
                init_from: args.init_from,
                init_acting_only: args.init_acting_only,
                live_view: args.live_view,
            })
        }
        Command::Bench {
            json,
            transport,
            transport_s,
            variants,
        } => {
            let report = if transport {
                crate::transport_bench::run_transport_bench(transport_s)?
            } else if variants {
                crate::bench::run_variants_bench()?
            } else {
                crate::bench::run_bench()?
            };
            if let Some(figures) = report.as_object() {
                for (name, value) in figures {
                    println!("{name:<32} {value}");
                }
            }
            if json {
                println!("{report}");
            }
            Ok(())
        }
        Command::Worker(args) => actor_worker::cli::work(args),
        Command::Plot { run_dir, out } => {
            for path in crate::plot::plot_run(&run_dir, out.as_deref())? {
                println!("{}", path.display());
            }
            Ok(())
        }
        Command::Export {
            config,
            run_name,
            out,
            format,
        } => {
            let mut config = config.resolve()?;
            if let Some(name) = run_name {
                config.apply_override(&format!("run.name=\"{name}\""))?;
            }
            train::export_policy(&config, &out, format)
        }
        Command::Diagnose(args) => crate::diagnose::run(args),
        Command::Router {
            listen,
            zenoh_config,
        } => {
            let config = match zenoh_config {
                Some(path) => crate::router::RouterConfig::File(path),
                None => crate::router::RouterConfig::Listen(listen),
            };
            crate::router::run(&config).context("router")
        }
    }
}
