//! `learner diagnose`: the estimator diagnostics of the paper's Fig. 6 on a run's latest
//! checkpoint ([`actor_worker::offline::diagnose`]). It lives with the learner because z_l needs the
//! scan encoders and the feature encoder, which only the training checkpoint carries.

use crate::train::{read_trainer, run_dir};
use actor_worker::offline::diagnose::{run_diagnostics, DiagnoseOptions, DEFAULT_COURSE};
use actor_worker::sim::RobotDescription;
use actor_worker::terrain::TerrainKind;
use anyhow::Context;
use clap::Args;
use common::cli::{plot_font, ConfigArgs, Progress};
use std::path::PathBuf;

/// The command line of `learner diagnose`.
#[derive(Debug, Args)]
pub struct DiagnoseArgs {
    #[command(flatten)]
    /// The run's configuration: pass the run's `runs/<name>/config.toml`.
    pub config: ConfigArgs,
    /// Run name; overrides `run.name` (the checkpoint is `<output_dir>/<name>/checkpoint.bin`).
    #[arg(long)]
    pub run_name: Option<String>,
    /// The course's terrains in order (comma-separated Table II names); default
    /// slope_up,stairs_up,flat_tunnel,stairs_tunnel_up,stairs_tunnel_down.
    #[arg(long, value_delimiter = ',')]
    pub terrains: Vec<String>,
    /// Curriculum difficulty of every terrain, 0 (easiest) … 1 (hardest of Table II).
    #[arg(long, default_value_t = 0.5)]
    pub difficulty: f32,
    /// Robots per terrain.
    #[arg(long, default_value_t = 16)]
    pub robots: usize,
    /// Longest time per terrain (s).
    #[arg(long, default_value_t = 10.0)]
    pub segment_s: f32,
    /// Commanded forward speed (m/s).
    #[arg(long, default_value_t = 0.5)]
    pub speed_m_s: f32,
    /// Seed of the courses.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Trace steps per t-SNE (exact t-SNE is quadratic in this).
    #[arg(long, default_value_t = 1000)]
    pub tsne_points: usize,
    /// Where to write `diagnostics.md`, `diagnostics.json` and the plots; default
    /// `<output_dir>/<name>/diagnostics`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the report as one JSON object on the last line.
    #[arg(long)]
    pub json: bool,
}

/// Runs `learner diagnose`.
///
/// # Errors
/// A bad configuration or terrain name, a missing or damaged checkpoint, a failing run, or
/// outputs that cannot be written.
pub fn run(args: DiagnoseArgs) -> anyhow::Result<()> {
    let mut config = args.config.resolve()?;
    if let Some(name) = &args.run_name {
        config.apply_override(&format!("run.name=\"{name}\""))?;
    }
    let course = if args.terrains.is_empty() {
        DEFAULT_COURSE.to_vec()
    } else {
        args.terrains
            .iter()
            .map(|name| {
                TerrainKind::parse(name)
                    .filter(|kind| *kind != TerrainKind::Flat)
                    .with_context(|| {
                        format!(
                            "unknown terrain `{name}`; expected one of slope_up, slope_down, \
                         stairs_up, stairs_down, stairs_tunnel_up, stairs_tunnel_down, flat_tunnel"
                        )
                    })
            })
            .collect::<anyhow::Result<Vec<_>>>()?
    };
    if !(0.0..=1.0).contains(&args.difficulty) {
        anyhow::bail!("--difficulty {} is outside 0–1", args.difficulty);
    }
    let (checkpoint, trainer) = read_trainer(&run_dir(&config), &config.ppo)?;
    let robot = RobotDescription::from_config(&config.sim)?;
    let options = DiagnoseOptions {
        course,
        difficulty: args.difficulty,
        robots: args.robots,
        segment_s: args.segment_s,
        speed_m_s: args.speed_m_s,
        seed: args.seed,
        tsne_points: args.tsne_points,
        ..DiagnoseOptions::default()
    };
    let mut progress: Option<Progress> = None;
    let report = run_diagnostics(
        trainer.networks(),
        trainer.normalizer().cloned(),
        &config,
        &robot,
        &options,
        |done, total| {
            progress
                .get_or_insert_with(|| Progress::new("diagnose: terrains", total as u64))
                .set(done as u64);
        },
    )?;
    if let Some(progress) = progress {
        progress.finish();
    }
    let out_dir = args
        .out
        .unwrap_or_else(|| run_dir(&config).join("diagnostics"));
    std::fs::create_dir_all(&out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    let markdown = format!(
        "Checkpoint of iteration {} (policy version {}).\n\n{}",
        checkpoint.iteration,
        checkpoint.policy_version,
        report.to_markdown()
    );
    let json = serde_json::to_string(&report)?;
    for (file, text) in [("diagnostics.md", &markdown), ("diagnostics.json", &json)] {
        let path = out_dir.join(file);
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    let font = plot_font();
    let plots = report.write_plots(&out_dir, font.as_ref())?;
    println!("{markdown}");
    for path in plots {
        println!("{}", path.display());
    }
    if args.json {
        println!("{json}");
    }
    Ok(())
}
