//! The `actor_worker` command line: argument parsing and dispatch, nothing else.

use crate::worker::{self, WorkerOptions};
use clap::{Args, Parser, Subcommand};
use common::cli::{init_tracing, plot_font, ConfigArgs, Progress};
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
    /// The paper's success-rate protocol through flat tunnels and stairs tunnels up and down
    /// (forward, backward, left, right); prints the table and writes it as Markdown and JSON.
    Eval(EvalArgs),
    /// One episode through a tunnel recorded as a 3D scene (MCAP for Foxglove): terrain,
    /// robot shapes and contacts, base frame, true and estimated collision states.
    Record(RecordArgs),
    /// A policy on its run's training mix at the curriculum's own levels: per terrain kind
    /// and traversal, how episodes end, distance walked against course length, promotions
    /// and demotions.
    Mix(MixArgs),
    /// Several policies' `eval` reports side by side (the paper's Fig. 5A): per terrain and
    /// relative height, each method's success rate averaged over directions, as a table and
    /// one bar plot per terrain.
    Compare(CompareArgs),
}

/// Arguments of `compare`.
#[derive(Debug, Clone, Args)]
pub struct CompareArgs {
    /// A method's report, `NAME=PATH`: PATH an `eval.json` or the folder `eval --out` wrote.
    /// Repeat per method; repeat a NAME to merge its reports (e.g. flat and stairs runs).
    #[arg(long = "report", required = true)]
    pub reports: Vec<String>,
    /// Where to write `compare.md` and `compare_<terrain>.png`.
    #[arg(long, default_value = "compare")]
    pub out: PathBuf,
}

fn compare(args: CompareArgs) -> anyhow::Result<()> {
    use crate::offline::compare::{parse_report_argument, read_report, Comparison};
    use anyhow::Context;
    let mut reports = Vec::with_capacity(args.reports.len());
    for argument in &args.reports {
        let (name, path) = parse_report_argument(argument)?;
        let report = read_report(&path)?;
        reports.push((name, path, report));
    }
    let comparison = Comparison::new(reports)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let markdown = comparison.to_markdown();
    std::fs::write(args.out.join("compare.md"), &markdown)?;
    let font = plot_font();
    let plots = comparison.write_plots(&args.out, font.as_ref())?;
    println!("{markdown}");
    println!(
        "written: {}, {}",
        args.out.join("compare.md").display(),
        plots
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}

/// Arguments of `mix`.
#[derive(Debug, Clone, Args)]
pub struct MixArgs {
    #[command(flatten)]
    /// The run's configuration: pass the run's `runs/<name>/config.toml` (a crawl-mix run).
    pub config: ConfigArgs,
    /// The policy (safetensors of the acting networks: `learner export --out FILE`).
    #[arg(long)]
    pub policy: PathBuf,
    /// Environments, spread over the kinds in the mix's proportions.
    #[arg(long, default_value_t = 140)]
    pub robots: usize,
    /// Simulated time (s).
    #[arg(long, default_value_t = 60.0)]
    pub duration_s: f32,
    /// Seed.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Turn domain randomization and pushes off (on by default, as the run trained).
    #[arg(long)]
    pub no_randomization: bool,
    /// Print the report as one JSON object instead of Markdown.
    #[arg(long)]
    pub json: bool,
}

fn mix(args: MixArgs) -> anyhow::Result<()> {
    let (config, robot, networks) = load_policy_run(&args.config, &args.policy)?;
    let options = crate::offline::mix_report::MixOptions {
        robots: args.robots,
        duration_s: args.duration_s,
        seed: args.seed,
        domain_randomization: config.sim.domain_randomization && !args.no_randomization,
    };
    let mut progress: Option<Progress> = None;
    let report = crate::offline::mix_report::run_mix_report(
        &networks,
        &config,
        &robot,
        &options,
        |done, total| {
            progress
                .get_or_insert_with(|| Progress::new("mix: policy steps", total as u64))
                .set(done as u64);
        },
    )?;
    if let Some(progress) = progress {
        progress.finish();
    }
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", report.to_markdown());
    }
    Ok(())
}

/// Arguments of `eval`.
#[derive(Debug, Clone, Args)]
pub struct EvalArgs {
    #[command(flatten)]
    /// The run's configuration (the `[sim]` and `[reward]` sections are used): pass the run's
    /// `runs/<name>/config.toml`.
    pub config: ConfigArgs,
    /// The policy (safetensors of the acting networks: `learner export --out FILE`).
    #[arg(long, alias = "checkpoint")]
    pub policy: PathBuf,
    /// Robots per cell and seed (the paper: 2000).
    #[arg(long, default_value_t = 2000)]
    pub robots: usize,
    /// Seeds (the paper: 10).
    #[arg(long, default_value_t = 10)]
    pub seeds: usize,
    /// The first seed.
    #[arg(long, default_value_t = 1)]
    pub first_seed: u64,
    /// Episode length (s).
    #[arg(long, default_value_t = 20.0)]
    pub duration_s: f32,
    /// Commanded speed through the tunnel (m/s).
    #[arg(long, default_value_t = 0.5)]
    pub speed_m_s: f32,
    /// Act with the policy's Gaussian (μ + σ·ε, as in training) instead of its mean.
    #[arg(long)]
    pub sample_actions: bool,
    /// Terrains: `flat_tunnel`, `stairs_tunnel_up`, `stairs_tunnel_down` (comma-separated;
    /// `stairs_tunnel` is the stairs tunnel walked up).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "flat_tunnel,stairs_tunnel_up,stairs_tunnel_down"
    )]
    pub terrains: Vec<String>,
    /// Relative heights (tunnel height / 0.20 m), comma-separated, for every terrain;
    /// default: flat 1.10,1.25,1.50,1.75,2.00 and stairs 1.25,1.50,1.75.
    #[arg(long, value_delimiter = ',')]
    pub heights: Vec<f32>,
    /// Directions: `forward`, `backward`, `left`, `right` (comma-separated; `lateral` is
    /// both sideways directions).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "forward,backward,left,right"
    )]
    pub directions: Vec<String>,
    /// Where to write `eval.md`, `eval.json` and the `success_<terrain>.png` plots; default:
    /// `eval/` beside the policy file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the report as one JSON object on the last line.
    #[arg(long)]
    pub json: bool,
}

/// The run's config, its robot and a policy file: what `eval` and `record` start from.
fn load_policy_run(
    config: &ConfigArgs,
    policy: &std::path::Path,
) -> anyhow::Result<(
    RunConfig,
    crate::sim::RobotDescription,
    common::nn::PolicyNetworks,
)> {
    use anyhow::Context;
    let config = config.resolve()?;
    let robot = crate::sim::RobotDescription::from_config(&config.sim)?;
    let bytes = std::fs::read(policy).with_context(|| format!("reading {}", policy.display()))?;
    let networks = common::nn::PolicyNetworks::from_safetensors(&bytes)
        .with_context(|| format!("{} is not a policy safetensors file", policy.display()))?;
    Ok((config, robot, networks))
}

/// An evaluation terrain by name, or an error listing the names.
fn parse_terrain(name: &str) -> anyhow::Result<crate::offline::eval::EvalTerrain> {
    crate::offline::eval::EvalTerrain::parse(name).ok_or_else(|| {
        anyhow::anyhow!(
            "unknown terrain `{name}` (expected flat_tunnel, stairs_tunnel_up or stairs_tunnel_down)"
        )
    })
}

/// An evaluation direction by name, or an error listing the names.
fn parse_directions(name: &str) -> anyhow::Result<Vec<crate::offline::eval::EvalDirection>> {
    crate::offline::eval::EvalDirection::parse_many(name).ok_or_else(|| {
        anyhow::anyhow!(
            "unknown direction `{name}` (expected forward, backward, left, right or lateral)"
        )
    })
}

/// One direction by name (`lateral` is left side first), for `record`.
fn parse_direction(name: &str) -> anyhow::Result<crate::offline::eval::EvalDirection> {
    parse_directions(name)?
        .first()
        .copied()
        .ok_or_else(|| anyhow::anyhow!("no direction in `{name}`"))
}

/// Arguments of `record`.
#[derive(Debug, Clone, Args)]
pub struct RecordArgs {
    #[command(flatten)]
    /// The run's configuration: pass the run's `runs/<name>/config.toml`.
    pub config: ConfigArgs,
    /// The policy (safetensors of the acting networks: `learner export --out FILE`).
    #[arg(long)]
    pub policy: PathBuf,
    /// Terrain: `flat_tunnel`, `stairs_tunnel_up` or `stairs_tunnel_down`.
    #[arg(long, default_value = "flat_tunnel")]
    pub terrain: String,
    /// Relative height (tunnel height / 0.20 m).
    #[arg(long, default_value_t = 1.5)]
    pub height: f32,
    /// Direction: `forward`, `backward`, `left` or `right` (`lateral`: left).
    #[arg(long, default_value = "forward")]
    pub direction: String,
    /// Longest episode (s).
    #[arg(long, default_value_t = 20.0)]
    pub duration_s: f32,
    /// Commanded speed (m/s).
    #[arg(long, default_value_t = 0.5)]
    pub speed_m_s: f32,
    /// Seed of the course and the reset.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The MCAP file to write.
    #[arg(long, default_value = "scene.mcap")]
    pub out: PathBuf,
    /// Also play the episode live, at real time, on a Foxglove WebSocket at HOST:PORT (e.g.
    /// 127.0.0.1:8765); it starts when a client connects (or after 60 s).
    #[arg(long, value_name = "HOST:PORT")]
    pub live_view: Option<String>,
}

fn record(args: RecordArgs) -> anyhow::Result<()> {
    let (config, robot, networks) = load_policy_run(&args.config, &args.policy)?;
    let options = crate::offline::scene::SceneOptions {
        terrain: parse_terrain(&args.terrain)?,
        relative_height: args.height,
        direction: parse_direction(&args.direction)?,
        duration_s: args.duration_s,
        speed_m_s: args.speed_m_s,
        seed: args.seed,
    };
    let live = match &args.live_view {
        Some(address) => {
            let view = common::live_view::LiveView::start(address, "ppl-rs record")?;
            println!(
                "live view on ws://{address}: in Foxglove, Open connection → Foxglove WebSocket; waiting for a client…"
            );
            let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
            while view.client_count() == 0 && std::time::Instant::now() < deadline {
                std::thread::sleep(std::time::Duration::from_millis(100));
            }
            Some(view)
        }
        None => None,
    };
    let summary =
        crate::offline::scene::record_scene(&networks, &config, &robot, &options, &args.out, live)?;
    let outcome = match (summary.passed_exit, summary.ended_by) {
        (true, _) => "passed the tunnel exit".to_owned(),
        (false, Some(end)) => format!("ended by {end} before the exit"),
        (false, None) => "did not reach the exit".to_owned(),
    };
    println!(
        "{} steps ({:.1} s), {outcome}; {} messages written to {} (open it in Foxglove: 3D panel, frame `world`)",
        summary.steps,
        summary.steps as f32 * common::layout::POLICY_DT_S,
        summary.messages,
        args.out.display()
    );
    Ok(())
}

fn eval(args: EvalArgs) -> anyhow::Result<()> {
    use crate::offline::eval::{run_eval, EvalOptions};
    use anyhow::Context;
    let (config, robot, networks) = load_policy_run(&args.config, &args.policy)?;
    let mut terrains = Vec::new();
    for name in &args.terrains {
        let terrain = parse_terrain(name)?;
        let heights = if args.heights.is_empty() {
            terrain.default_relative_heights()
        } else {
            args.heights.clone()
        };
        terrains.push((terrain, heights));
    }
    let mut directions = Vec::new();
    for name in &args.directions {
        for direction in parse_directions(name)? {
            if !directions.contains(&direction) {
                directions.push(direction);
            }
        }
    }
    let options = EvalOptions {
        robots: args.robots,
        seeds: args.seeds,
        first_seed: args.first_seed,
        duration_s: args.duration_s,
        speed_m_s: args.speed_m_s,
        terrains,
        directions,
        sample_actions: args.sample_actions,
    };
    let mut progress: Option<Progress> = None;
    let report = run_eval(&networks, &config, &robot, &options, |done, total| {
        progress
            .get_or_insert_with(|| Progress::new("eval: cells×seeds", total as u64))
            .set(done as u64);
    })?;
    if let Some(progress) = progress {
        progress.finish();
    }
    let out_dir = match args.out {
        Some(dir) => dir,
        None => args
            .policy
            .parent()
            .map_or_else(|| PathBuf::from("eval"), |parent| parent.join("eval")),
    };
    std::fs::create_dir_all(&out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    let markdown = report.to_markdown();
    let json = serde_json::to_string_pretty(&report)?;
    std::fs::write(out_dir.join("eval.md"), &markdown)?;
    std::fs::write(out_dir.join("eval.json"), &json)?;
    let font = plot_font();
    let plots = report.write_plots(&out_dir, font.as_ref())?;
    println!("{markdown}");
    println!(
        "written: {}, {}, {}",
        out_dir.join("eval.md").display(),
        out_dir.join("eval.json").display(),
        plots
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    }
    Ok(())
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
        Command::Eval(args) => eval(args),
        Command::Record(args) => record(args),
        Command::Mix(args) => mix(args),
        Command::Compare(args) => compare(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::FAILURE
        }
    }
}
