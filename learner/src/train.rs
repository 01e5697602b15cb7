//! The training loop of the learner process, in the order a reader expects (rsl_rl's
//! `learn()`): collect chunks from the workers → returns → update → stats, then publish the
//! new weights. `--local` also starts the rollout workers on this machine.

use crate::buffer::RolloutBatch;
use crate::curriculum::RunCurriculum;
use crate::link::{LearnerLink, ReceivedChunk};
use crate::metrics::{
    batch_privileged_view_std, batch_tracking_lin_vel, IterationInputs, IterationRecord, MetricsLog,
};
use crate::ppo::{ComputeOptions, PplTrainer};
use crate::run_checkpoint::{RunCheckpoint, TrainingState};
use crate::train_log::TrainLog;
use anyhow::{bail, Context};
use common::cli::Progress as ProgressBar;
use common::config::{BusMode, RunConfig};
use common::keys::RunKeys;
use common::layout::{
    COMMAND_DIM, HISTORY_DIM, NUM_JOINTS, PRIVILEGED_DIM, PROPRIO_DIM, SCAN_MAX_RANGE_M,
};
use common::live_view::LiveView;
use common::nn::{PplLayout, POLAR_SCAN_DIMS};
use common::wire::{CurriculumLevels, EpisodeStatistics, MetricsMessage, TrajectoryChunk};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How `learner train` was asked to run.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// The resolved run configuration.
    pub config: RunConfig,
    /// Start the workers on this machine (Zenoh peers on loopback).
    pub local: bool,
    /// Stop after this many iterations (counted from the start of the run, resumes included).
    pub max_iterations: Option<u64>,
    /// Stop after this many minutes of this process's wall time.
    pub max_minutes: Option<f64>,
    /// Continue from the run's checkpoint.
    pub resume: bool,
    /// Start a new run from the networks of another run's latest checkpoint (its folder,
    /// e.g. `runs/flat`): warm start, see [`PplTrainer::warm_started`].
    pub init_from: Option<std::path::PathBuf>,
    /// With `init_from`, take the acting networks only
    /// ([`PplTrainer::warm_started_acting`]): fresh scan encoders, feature encoder and critic.
    pub init_acting_only: bool,
    /// Serve the training log's channels live on a Foxglove WebSocket at this `HOST:PORT`.
    pub live_view: Option<String>,
}

/// Episode statistics over a window of at least this many recent episodes (rsl_rl keeps 100).
const EPISODE_WINDOW: u32 = 100;

/// Trains until a limit is reached or Ctrl-C; writes metrics and checkpoints under
/// `runs/<name>/`.
///
/// # Errors
/// When the run folder, the checkpoint, the bus or a local worker cannot be set up. Bad
/// messages from workers are counted, never fatal.
pub fn run(options: TrainOptions) -> anyhow::Result<()> {
    let TrainOptions {
        config,
        local,
        max_iterations,
        max_minutes,
        resume,
        init_from,
        init_acting_only,
        live_view,
    } = options;
    if resume && init_from.is_some() {
        bail!(
            "--resume continues this run's own checkpoint; --init-from starts a new run: pass one"
        );
    }
    let run_dir = run_dir(&config);
    std::fs::create_dir_all(&run_dir)
        .with_context(|| format!("creating the run folder {}", run_dir.display()))?;
    let checkpoint_path = RunCheckpoint::latest_path(&run_dir);
    // Before the bus and the workers: a taken port fails the run before anything starts.
    let live_view = match &live_view {
        Some(address) => {
            let view = LiveView::start(address, &format!("ppl-rs learner `{}`", config.run.name))?;
            println!(
                "live view: Foxglove → Open connection → Foxglove WebSocket → ws://{address} (port {})",
                view.port()
            );
            Some(view)
        }
        None => None,
    };

    let (mut trainer, mut progress, training_state) = if resume {
        let (checkpoint, trainer) = read_trainer(&run_dir, &config.ppo)
            .map_err(|error| with_older_generations(error, &run_dir))?;
        let (theirs, ours) = (
            trainer.networks().layout().scan_dims(),
            config.sim.privileged_view.half_dims(),
        );
        if theirs != ours {
            bail!(
                "the checkpoint's ground and space encoders take {} + {} values, but \
                 sim.privileged_view = {:?} gives {} + {}: resume with the view the run was \
                 trained on",
                theirs.0,
                theirs.1,
                config.sim.privileged_view,
                ours.0,
                ours.1
            );
        }
        if !trainer
            .networks()
            .layout()
            .config()
            .same_widths(&config.network)
        {
            bail!(
                "the checkpoint's networks are {:?}, but this config's [network] is {:?}: \
                 resume with the widths and encoders the run was trained with",
                trainer.networks().layout().config(),
                config.network
            );
        }
        let mut trainer = trainer;
        let canonicalized = config.network.mirror_canonicalization;
        if trainer.networks().layout().config().mirror_canonicalization != canonicalized {
            tracing::info!(
                canonicalized,
                "network.mirror_canonicalization changes at this resume"
            );
            trainer.set_mirror_canonicalization(canonicalized);
        }
        tracing::info!(
            iteration = checkpoint.iteration,
            curriculum_mean_level = checkpoint.training_state.curriculum.mean_level(None),
            "resuming"
        );
        (
            trainer,
            Progress::from_checkpoint(&checkpoint),
            checkpoint.training_state,
        )
    } else {
        if checkpoint_path.exists() {
            bail!(
                "{} already holds a run: pass --resume to continue it, or choose another --run-name",
                run_dir.display()
            );
        }
        let trainer = match &init_from {
            Some(source_dir) => {
                let (source, source_trainer) = read_trainer(source_dir, &config.ppo)?;
                tracing::info!(
                    from = %source_dir.display(),
                    iteration = source.iteration,
                    acting_only = init_acting_only,
                    "starting from another run's networks"
                );
                let start = if init_acting_only {
                    PplTrainer::warm_started_acting
                } else {
                    PplTrainer::warm_started
                };
                start(
                    &run_layout(&config),
                    &config.ppo,
                    config.run.seed,
                    &source_trainer,
                )?
            }
            None => PplTrainer::with_layout(
                run_layout(&config),
                &config.ppo,
                config.run.seed,
                ComputeOptions::default(),
            )?,
        };
        (
            trainer,
            Progress::fresh(config.run.seed),
            TrainingState::default(),
        )
    };
    let mut curriculum = RunCurriculum::restored(training_state.curriculum);
    let mut window: VecDeque<EpisodeStatistics> = training_state.episode_window.into();

    // config.toml is what the workers read: it keeps the `[bus]` listen endpoints of the
    // file (any free port by default), while the learner itself listens where its workers
    // are told to connect.
    let config_path = run_dir.join("config.toml");
    std::fs::write(&config_path, config.to_toml_string()?)
        .with_context(|| format!("writing {}", config_path.display()))?;
    let mut learner_bus = config.bus.clone();
    let local_endpoint = if local {
        let port = free_loopback_port()?;
        let endpoint = format!("tcp/127.0.0.1:{port}");
        learner_bus.mode = BusMode::Peer;
        learner_bus.listen = vec![endpoint.clone()];
        Some(endpoint)
    } else {
        None
    };
    let session = common::bus::open_session(&learner_bus, &[])?;
    let keys = RunKeys::new(&config.run.name);
    // A fresh id for this process: version numbers repeat after a crash and resume, so
    // weights and chunks carry it and neither side mistakes the dead learner's for ours.
    let incarnation = rand::random::<u64>().max(1);
    let mut link = LearnerLink::new(session, keys, progress.run_id)?
        .expecting_steps_per_env(config.ppo.steps_per_env)
        .expecting_scan_dims(config.sim.scan_dims())
        .expecting_learner_incarnation(incarnation);
    link.publish_weights(
        progress.policy_version,
        weights_message(
            &trainer,
            &curriculum.current(progress.iteration),
            incarnation,
        )?,
    );

    let mut workers = match &local_endpoint {
        Some(endpoint) => LocalWorkers::spawn(&config, &config_path, &run_dir, endpoint)?,
        None => LocalWorkers::none(),
    };
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))?;

    let metrics_path = run_dir.join("metrics.jsonl");
    // train.mcap is rebuilt from metrics.jsonl on resume (an MCAP file cannot be appended).
    let mut train_log = Some(TrainLog::create_replaying(
        &run_dir.join("train.mcap"),
        &metrics_path,
        progress.wall_s,
        live_view.clone(),
    )?);
    let mut metrics = MetricsLog::open(&metrics_path)?;
    let started = Instant::now();
    let wall_offset_s = progress.wall_s;
    let batch_env_steps = config.ppo.batch_env_steps;
    println!(
        "training run `{}` ({}), {} env steps per update, outputs in {}",
        config.run.name,
        if local { "local" } else { "cluster" },
        batch_env_steps,
        run_dir.display()
    );
    let f32_kernels = if config.ppo.f32_kernels == common::config::F32Kernels::Faer {
        "faer's kernels (ppo.f32_kernels = \"faer\")"
    } else if common::nn::matrix::f32_avx2_kernel_runs() {
        "the project's AVX2 kernel for the large products (AVX2, no AVX-512 here)"
    } else {
        "faer's kernels"
    };
    match config.ppo.precision {
        common::config::Precision::Bf16 if common::nn::matrix::bf16_native() => {
            println!("ppo.precision = \"bf16\": bf16 GEMM operands on AVX512-BF16, f32 sums")
        }
        common::config::Precision::Bf16 => println!(
            "ppo.precision = \"bf16\": this CPU has no bf16 instructions; the update runs in \
             f32 on {f32_kernels}"
        ),
        common::config::Precision::F32 => {
            println!("ppo.precision = \"f32\": GEMMs on {f32_kernels}")
        }
    }
    // A bar towards the run's limit, on a terminal (the iteration lines are the log):
    // iterations when that limit is set, else seconds.
    let start_iteration = progress.iteration;
    let bar = match (max_iterations, max_minutes) {
        (Some(max), _) => Some(ProgressBar::terminal_only(
            "train (iterations)",
            max.saturating_sub(start_iteration),
        )),
        (None, Some(minutes)) => Some(ProgressBar::terminal_only(
            "train (seconds)",
            (minutes * 60.0).round() as u64,
        )),
        (None, None) => None,
    };
    let stop_reason = loop {
        if stop.load(Ordering::SeqCst) {
            break "interrupted";
        }
        if max_iterations.is_some_and(|max| progress.iteration >= max) {
            break "iteration limit reached";
        }
        if max_minutes.is_some_and(|max| started.elapsed().as_secs_f64() >= max * 60.0) {
            break "time limit reached";
        }

        // 1. Collect: whole chunks from any workers, within the policy-lag bound.
        let collect_started = Instant::now();
        let oldest = progress
            .policy_version
            .saturating_sub(config.bus.max_policy_lag);
        let mut chunks: Vec<ReceivedChunk> = Vec::new();
        let mut samples = 0usize;
        let mut last_notice = Instant::now();
        while samples < batch_env_steps {
            if stop.load(Ordering::SeqCst) {
                break;
            }
            workers.restart_dead(&config_path, &run_dir)?;
            match link.receive_chunk(Duration::from_millis(500), oldest..=progress.policy_version) {
                Some(received) => {
                    samples += (received.chunk.num_envs * received.chunk.num_steps) as usize;
                    chunks.push(received);
                }
                None if last_notice.elapsed() > Duration::from_secs(10) => {
                    let alive = link.live_workers().len();
                    println!("waiting for trajectories: {samples}/{batch_env_steps} env steps, {alive} workers alive");
                    last_notice = Instant::now();
                }
                None => {}
            }
        }
        if samples < batch_env_steps {
            break "interrupted";
        }
        let collect_s = collect_started.elapsed().as_secs_f64();

        // 2–3. Returns and update (GAE, PPO + PPL-Net losses).
        let learn_started = Instant::now();
        let policy_lag = chunks
            .iter()
            .map(|c| progress.policy_version.saturating_sub(c.policy_version) as f64)
            .sum::<f64>()
            / chunks.len() as f64;
        let parts: Vec<RolloutBatch> = chunks
            .iter()
            .map(|c| rollout_from_chunk(&c.chunk))
            .collect();
        let mut batch = RolloutBatch::concat_envs(&parts)?;
        if trainer.mirror_canonicalization() {
            batch.canonicalize_in_place(trainer.mirror())?;
        }
        let stats = trainer.update(&batch)?;
        for received in &chunks {
            curriculum.observe(
                received.worker_id,
                progress.iteration,
                &received.chunk.curriculum,
            );
        }
        let regularization_scale =
            common::curriculum::regularization_scale(&config.reward, progress.policy_version);
        progress.iteration += 1;
        progress.policy_version += 1;
        progress.env_steps += samples as u64;
        let run_levels = curriculum.current(progress.iteration);
        link.publish_weights(
            progress.policy_version,
            weights_message(&trainer, &run_levels, incarnation)?,
        );
        let learn_s = learn_started.elapsed().as_secs_f64();

        // 4. Stats.
        for received in &chunks {
            window.push_back(received.chunk.episodes.clone());
        }
        while window.len() > 1
            && window.iter().skip(1).map(|s| s.episodes).sum::<u32>() >= EPISODE_WINDOW
        {
            window.pop_front();
        }
        let mut episodes = EpisodeStatistics::default();
        window.iter().for_each(|s| episodes.merge(s));
        let wall_s = wall_offset_s + started.elapsed().as_secs_f64();
        let live_workers = link.live_workers().len();
        let record = IterationRecord::new(IterationInputs {
            iteration: progress.iteration,
            wall_s,
            env_steps: progress.env_steps,
            collect_s,
            learn_s,
            policy_lag,
            tracking_lin_vel: batch_tracking_lin_vel(chunks.iter().map(|c| &c.chunk)),
            privileged_view_std: batch_privileged_view_std(chunks.iter().map(|c| &c.chunk)),
            live_workers,
            episodes: &episodes,
            update: &stats,
            counters: &link.counters,
            batch_env_steps: samples,
            regularization_scale: f64::from(regularization_scale),
            curriculum_entry_levels: config.sim.curriculum_entry_levels,
            curriculum: &run_levels,
        });
        match &bar {
            Some(bar) => {
                bar.println(&record.progress_line());
                bar.set(if max_iterations.is_some() {
                    progress.iteration - start_iteration
                } else {
                    started.elapsed().as_secs()
                });
            }
            None => println!("{}", record.progress_line()),
        }
        metrics.append(&record)?;
        if let Some(log) = &mut train_log {
            if let Err(error) = log.append(&record) {
                // metrics.jsonl has the record; the MCAP view stops here, training goes on.
                tracing::warn!(%error, "the MCAP training log failed; it stops here");
                train_log = None;
            }
        }
        if let Err(error) = link.publish_metrics(MetricsMessage {
            iteration: progress.iteration,
            values: record.values.clone(),
        }) {
            tracing::warn!(%error, "could not publish metrics");
        }
        progress.wall_s = wall_s;
        if progress.iteration % config.bus.checkpoint_every == 0 {
            let state = training_state_now(&mut curriculum, &window, progress.iteration);
            write_checkpoint(&trainer, &progress, state, &checkpoint_path, &config.bus)?;
        }
    };
    if let Some(bar) = &bar {
        bar.finish();
    }
    progress.wall_s = wall_offset_s + started.elapsed().as_secs_f64();
    let state = training_state_now(&mut curriculum, &window, progress.iteration);
    write_checkpoint(&trainer, &progress, state, &checkpoint_path, &config.bus)?;
    if let Some(log) = train_log {
        if let Err(error) = log.finish() {
            tracing::warn!(%error, "could not finish the MCAP training log");
        }
    }
    println!(
        "stopped ({stop_reason}) after iteration {}; checkpoint {}",
        progress.iteration,
        checkpoint_path.display()
    );
    link.publish_stop(stop_reason);
    workers.shut_down(Duration::from_secs(5));
    Ok(())
}

/// The file format of `learner export`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ExportFormat {
    /// The acting networks as safetensors (PyTorch `state_dict` names): what workers and
    /// deploy load.
    Safetensors,
    /// The deployed graph as ONNX ([`crate::onnx`]), with the Go2's default pose for eq. 2.
    Onnx,
}

/// Writes the acting networks of the run's checkpoint to `out` in `format`.
///
/// # Errors
/// When the checkpoint is missing or damaged, or `out` cannot be written.
pub fn export_policy(config: &RunConfig, out: &Path, format: ExportFormat) -> anyhow::Result<()> {
    let (checkpoint, mut trainer) = read_trainer(&run_dir(config), &config.ppo)?;
    // A canonicalized run exports canonicalized; one trained without may be exported as its
    // left half and that half's mirror image (`--set network.mirror_canonicalization=true`).
    if config.network.mirror_canonicalization {
        trainer.set_mirror_canonicalization(true);
    }
    let bytes = match format {
        ExportFormat::Safetensors => {
            let mut metadata = std::collections::BTreeMap::new();
            policy_contract(config)?.write_metadata(&mut metadata);
            let config_toml = toml::to_string(config).context("serialising the run config")?;
            common::nn::PolicyProvenance {
                policy_version: checkpoint.policy_version,
                run_id: format!("{:016x}", checkpoint.run_id),
                config_crc32: common::nn::PolicyProvenance::config_checksum(&config_toml),
            }
            .write_metadata(&mut metadata);
            trainer
                .to_policy_networks()
                .to_safetensors_with_metadata(metadata)?
        }
        ExportFormat::Onnx => crate::onnx::policy_to_onnx(
            &trainer.to_policy_networks(),
            &crate::onnx::OnnxExportInfo {
                default_joint_pos_rad: policy_contract(config)?.default_joint_pos_rad,
                policy_version: checkpoint.policy_version,
                run_id: format!("{:016x}", checkpoint.run_id),
            },
        ),
    };
    std::fs::write(out, bytes).with_context(|| format!("writing {}", out.display()))?;
    println!(
        "wrote the policy of iteration {} (version {}) to {} ({format:?})",
        checkpoint.iteration,
        checkpoint.policy_version,
        out.display()
    );
    Ok(())
}

/// What the run's policy must run under: this observation layout, eq. 2's scale, clip and
/// default pose (the robot description's), and the PD gains the simulator trained it with.
///
/// # Errors
/// When the run's `sim.robot_file` cannot be read.
pub fn policy_contract(config: &RunConfig) -> anyhow::Result<common::nn::PolicyContract> {
    let robot = actor_worker::sim::RobotDescription::from_config(&config.sim)
        .context("reading the run's robot description")?;
    Ok(common::nn::PolicyContract::with_this_layout(
        common::proprioception::ACTION_CLIP,
        robot.default_joint_pos_rad(),
        config.sim.kp_n_m_per_rad,
        config.sim.kd_n_m_s_per_rad,
    ))
}

/// The networks' layout of a run: its `[network]` widths and encoders that take its
/// privileged view ([`common::config::PrivilegedView::half_dims`]).
pub fn run_layout(config: &RunConfig) -> PplLayout {
    PplLayout::with_scan_dims(&config.network, config.sim.privileged_view.half_dims())
}

/// The folder of the run `config` names: `<output_dir>/<name>`.
pub fn run_dir(config: &RunConfig) -> std::path::PathBuf {
    Path::new(&config.run.output_dir).join(&config.run.name)
}

/// The latest checkpoint in `run_dir` and the trainer it holds (with `ppo` as its PPO
/// settings): what resuming, `--init-from`, `export` and `diagnose` start from.
///
/// # Errors
/// When the checkpoint is missing, truncated or damaged.
pub fn read_trainer(
    run_dir: &Path,
    ppo: &common::config::PpoConfig,
) -> anyhow::Result<(RunCheckpoint, PplTrainer)> {
    let path = RunCheckpoint::latest_path(run_dir);
    let checkpoint = RunCheckpoint::read(&path)?;
    let trainer =
        PplTrainer::from_checkpoint(&checkpoint.trainer_state, ppo, ComputeOptions::default())
            .with_context(|| format!("reading the trainer state of {}", path.display()))?;
    Ok((checkpoint, trainer))
}

/// `error` (reading a run's latest checkpoint), naming the older generations beside it that
/// a user may resume from instead.
fn with_older_generations(error: anyhow::Error, run_dir: &Path) -> anyhow::Error {
    let latest = RunCheckpoint::latest_path(run_dir);
    let older: Vec<String> = (1..common::config::MAX_CHECKPOINT_GENERATIONS)
        .map(|generation| RunCheckpoint::generation_path(&latest, generation))
        .take_while(|path| path.exists())
        .map(|path| path.display().to_string())
        .collect();
    if older.is_empty() {
        return error;
    }
    error.context(format!(
        "cannot resume from {}; older checkpoints: {} (copy one over it to resume from there)",
        latest.display(),
        older.join(", ")
    ))
}

/// The weights message: the acting networks, with the run's curriculum in their metadata
/// for joining workers ([`actor_worker`] starts a fresh batch at those levels) and this
/// learner's incarnation (workers tag their chunks with it).
fn weights_message(
    trainer: &PplTrainer,
    curriculum: &CurriculumLevels,
    incarnation: u64,
) -> anyhow::Result<Vec<u8>> {
    anyhow::ensure!(
        trainer.parameters_are_finite(),
        "refusing to publish non-finite weights"
    );
    let levels = (!curriculum.is_empty()).then_some(curriculum);
    Ok(trainer
        .to_policy_networks()
        .to_safetensors_for_run(levels, Some(incarnation))?)
}

/// The training distribution as the checkpoint keeps it.
fn training_state_now(
    curriculum: &mut RunCurriculum,
    window: &VecDeque<EpisodeStatistics>,
    iteration: u64,
) -> TrainingState {
    TrainingState {
        curriculum: curriculum.current(iteration),
        episode_window: window.iter().cloned().collect(),
    }
}

fn write_checkpoint(
    trainer: &PplTrainer,
    progress: &Progress,
    training_state: TrainingState,
    path: &Path,
    bus: &common::config::BusConfig,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        trainer.parameters_are_finite(),
        "the trainer's parameters are not finite: {} is left as it was",
        path.display()
    );
    let checkpoint = RunCheckpoint {
        run_id: progress.run_id,
        iteration: progress.iteration,
        policy_version: progress.policy_version,
        env_steps: progress.env_steps,
        wall_s: progress.wall_s,
        trainer_state: trainer.checkpoint_bytes()?,
        training_state,
    };
    checkpoint.write_keeping_generations(path, bus.checkpoint_generations)?;
    Ok(())
}

/// Counters of the run that a checkpoint carries.
#[derive(Debug, Clone)]
struct Progress {
    run_id: u64,
    iteration: u64,
    policy_version: u64,
    env_steps: u64,
    wall_s: f64,
}

impl Progress {
    fn fresh(seed: u64) -> Self {
        // The run id only has to differ between runs that could meet on one bus: the seed
        // mixed with the start time does.
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        let run_id = (seed.rotate_left(32) ^ nanos ^ u64::from(std::process::id())) | 1;
        Self {
            run_id,
            iteration: 0,
            policy_version: 0,
            env_steps: 0,
            wall_s: 0.0,
        }
    }

    fn from_checkpoint(checkpoint: &RunCheckpoint) -> Self {
        Self {
            run_id: checkpoint.run_id,
            iteration: checkpoint.iteration,
            policy_version: checkpoint.policy_version,
            env_steps: checkpoint.env_steps,
            wall_s: checkpoint.wall_s,
        }
    }
}

/// A free TCP port on loopback: the learner listens on it next.
fn free_loopback_port() -> anyhow::Result<u16> {
    common::bus::free_loopback_port().context("finding a free port")
}

/// The worker processes of local mode: this binary re-run as `learner worker`.
struct LocalWorkers {
    endpoint: String,
    children: Vec<LocalWorker>,
}

/// One local worker process.
struct LocalWorker {
    worker_id: u32,
    child: Child,
    started: Instant,
    quick_failures: u32,
}

/// A worker that exits sooner than this after its start counts as failing to start.
const QUICK_FAILURE: Duration = Duration::from_secs(10);

impl LocalWorkers {
    fn none() -> Self {
        Self {
            endpoint: String::new(),
            children: Vec::new(),
        }
    }

    fn spawn(
        config: &RunConfig,
        config_path: &Path,
        run_dir: &Path,
        endpoint: &str,
    ) -> anyhow::Result<Self> {
        let mut workers = Self {
            endpoint: endpoint.to_owned(),
            children: Vec::new(),
        };
        for worker_id in 1..=config.bus.local_workers as u32 {
            let child = workers.spawn_one(worker_id, config_path, run_dir)?;
            workers.children.push(LocalWorker {
                worker_id,
                child,
                started: Instant::now(),
                quick_failures: 0,
            });
        }
        Ok(workers)
    }

    fn spawn_one(
        &self,
        worker_id: u32,
        config_path: &Path,
        run_dir: &Path,
    ) -> anyhow::Result<Child> {
        let exe = std::env::current_exe().context("locating the learner binary")?;
        let log_path: PathBuf = run_dir.join(format!("worker-{worker_id}.log"));
        let log = std::fs::File::create(&log_path)
            .with_context(|| format!("creating {}", log_path.display()))?;
        let child = Command::new(exe)
            .arg("worker")
            .arg("--config")
            .arg(config_path)
            .arg("--connect")
            .arg(&self.endpoint)
            .arg("--worker-id")
            .arg(worker_id.to_string())
            .arg("--exit-with-parent")
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .context("starting a local worker")?;
        tracing::info!(worker_id, pid = child.id(), log = %log_path.display(), "local worker started");
        Ok(child)
    }

    /// Restarts local workers that exited (a crash must not stall the run); a worker that
    /// fails three times in a row within seconds of its start stops the run with its log.
    fn restart_dead(&mut self, config_path: &Path, run_dir: &Path) -> anyhow::Result<()> {
        for index in 0..self.children.len() {
            let worker = &mut self.children[index];
            let Ok(Some(status)) = worker.child.try_wait() else {
                continue;
            };
            let worker_id = worker.worker_id;
            if worker.started.elapsed() < QUICK_FAILURE {
                worker.quick_failures += 1;
            } else {
                worker.quick_failures = 0;
            }
            if worker.quick_failures >= 3 {
                let log_path = run_dir.join(format!("worker-{worker_id}.log"));
                let log = std::fs::read_to_string(&log_path).unwrap_or_default();
                let tail: Vec<&str> = log.lines().rev().take(5).collect();
                bail!(
                    "local worker {worker_id} keeps failing ({status}); last lines of {}:\n{}",
                    log_path.display(),
                    tail.into_iter().rev().collect::<Vec<_>>().join("\n")
                );
            }
            tracing::warn!(worker_id, %status, "local worker exited; restarting it");
            let quick_failures = worker.quick_failures;
            let child = self.spawn_one(worker_id, config_path, run_dir)?;
            self.children[index] = LocalWorker {
                worker_id,
                child,
                started: Instant::now(),
                quick_failures,
            };
        }
        Ok(())
    }

    /// Waits for the workers to exit after the stop message, then kills them. A worker that
    /// joined the bus after the stop was published never heard it (a worker still starting on
    /// a loaded machine): at half the grace each one still running gets SIGTERM, which it
    /// obeys as Ctrl-C between two steps; only one still running at `grace` is killed.
    fn shut_down(&mut self, grace: Duration) {
        let started = Instant::now();
        let wait_all = |children: &mut Vec<LocalWorker>, until: Instant| {
            while Instant::now() < until
                && children
                    .iter_mut()
                    .any(|worker| matches!(worker.child.try_wait(), Ok(None)))
            {
                std::thread::sleep(Duration::from_millis(50));
            }
        };
        wait_all(&mut self.children, started + grace / 2);
        for worker in &mut self.children {
            if matches!(worker.child.try_wait(), Ok(None)) {
                tracing::info!(
                    worker_id = worker.worker_id,
                    "worker still running after the stop message: sending it SIGTERM"
                );
                terminate(&worker.child);
            }
        }
        wait_all(&mut self.children, started + grace);
        for LocalWorker {
            worker_id, child, ..
        } in &mut self.children
        {
            if !matches!(child.try_wait(), Ok(Some(_))) {
                tracing::warn!(worker_id = *worker_id, "worker did not stop: killing it");
                let _ = child.kill();
                let _ = child.wait();
            }
        }
        self.children.clear();
    }
}

/// Asks a child process to stop as SLURM or systemd would (SIGTERM); where there is no
/// SIGTERM the caller's kill at the end of the grace does the job.
fn terminate(child: &Child) {
    #[cfg(unix)]
    if let Ok(pid) = i32::try_from(child.id()) {
        // A child that exited in between is not an error: the kill after the grace decides.
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(pid),
            nix::sys::signal::Signal::SIGTERM,
        );
    }
    #[cfg(not(unix))]
    let _ = child;
}

impl Drop for LocalWorkers {
    fn drop(&mut self) {
        for LocalWorker { child, .. } in &mut self.children {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// The learner's view of one worker chunk: step-major rows, o_p split off the history, the
/// last frame as the bootstrap observation, the privileged view at the chunk's own widths,
/// and no scans (a worker on flat ground that takes none) read as a polar scan of "nothing
/// within range" (1 m), what the ray casts return on open ground.
pub fn rollout_from_chunk(chunk: &TrajectoryChunk) -> RolloutBatch {
    let n = chunk.num_envs as usize;
    let t = chunk.num_steps as usize;
    let rows = n * t;
    let chunk_dims = (
        chunk.ground_scan_dim as usize,
        chunk.space_scan_dim as usize,
    );
    let takes_scans = chunk_dims != (0, 0);
    let scan_dims = if takes_scans {
        chunk_dims
    } else {
        POLAR_SCAN_DIMS
    };
    let mut batch = RolloutBatch::zeros_with_scan_dims(n, t, scan_dims);
    batch
        .history
        .copy_from_slice(&chunk.history[..rows * HISTORY_DIM]);
    for (proprio, history) in batch
        .proprio
        .chunks_exact_mut(PROPRIO_DIM)
        .zip(chunk.history.chunks_exact(HISTORY_DIM))
    {
        proprio.copy_from_slice(&history[HISTORY_DIM - PROPRIO_DIM..]);
    }
    batch
        .command
        .copy_from_slice(&chunk.command[..rows * COMMAND_DIM]);
    batch
        .privileged
        .copy_from_slice(&chunk.privileged[..rows * PRIVILEGED_DIM]);
    let scans = |scan: &[f32], width: usize, out: &mut Vec<f32>, bootstrap: &mut Vec<f32>| {
        if takes_scans {
            out.copy_from_slice(&scan[..rows * width]);
            bootstrap.copy_from_slice(&scan[rows * width..]);
        } else {
            out.fill(SCAN_MAX_RANGE_M);
            bootstrap.fill(SCAN_MAX_RANGE_M);
        }
    };
    scans(
        &chunk.ground_scan,
        scan_dims.0,
        &mut batch.ground_scan,
        &mut batch.bootstrap.ground_scan,
    );
    scans(
        &chunk.space_scan,
        scan_dims.1,
        &mut batch.space_scan,
        &mut batch.bootstrap.space_scan,
    );
    batch.actions.copy_from_slice(&chunk.actions);
    batch.action_log_probs.copy_from_slice(&chunk.log_prob);
    batch.action_means.copy_from_slice(&chunk.action_mean);
    for stds in batch.action_stds.chunks_exact_mut(NUM_JOINTS) {
        stds.copy_from_slice(&chunk.action_std);
    }
    batch.rewards.copy_from_slice(&chunk.rewards);
    for (flag, &value) in batch.dones.iter_mut().zip(&chunk.dones) {
        *flag = value != 0;
    }
    for (flag, &value) in batch.timeouts.iter_mut().zip(&chunk.timeouts) {
        *flag = value != 0;
    }
    batch.next_proprio.copy_from_slice(&chunk.next_proprio);
    let last = &chunk.history[rows * HISTORY_DIM..];
    for (proprio, history) in batch
        .bootstrap
        .proprio
        .chunks_exact_mut(PROPRIO_DIM)
        .zip(last.chunks_exact(HISTORY_DIM))
    {
        proprio.copy_from_slice(&history[HISTORY_DIM - PROPRIO_DIM..]);
    }
    batch
        .bootstrap
        .privileged
        .copy_from_slice(&chunk.privileged[rows * PRIVILEGED_DIM..]);
    batch
        .bootstrap
        .command
        .copy_from_slice(&chunk.command[rows * COMMAND_DIM..]);
    batch
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::{NetworkConfig, PpoConfig};
    use common::nn::{gaussian_log_prob, PolicyWorkspace};
    use rand::{Rng, SeedableRng};

    /// A local worker that never heard the stop message (here a process that knows no bus)
    /// is stopped by SIGTERM at half the grace, long before the kill at its end.
    #[cfg(unix)]
    #[test]
    fn a_worker_that_missed_the_stop_message_is_stopped_by_sigterm_before_the_kill() {
        let child = Command::new("sleep").arg("60").spawn().expect("run sleep");
        let mut workers = LocalWorkers {
            endpoint: String::new(),
            children: vec![LocalWorker {
                worker_id: 1,
                child,
                started: Instant::now(),
                quick_failures: 0,
            }],
        };
        let mut probe = Command::new("sleep").arg("60").spawn().expect("run sleep");
        let probe_pid = probe.id();
        let started = Instant::now();
        workers.shut_down(Duration::from_secs(6));
        let took = started.elapsed();
        // SIGTERM at 3 s ends `sleep`; the kill would only come at 6 s.
        assert!(
            took >= Duration::from_secs(3) && took < Duration::from_millis(5500),
            "shut down took {took:?}"
        );
        assert!(workers.children.is_empty());
        // Only the workers are signalled, not other children of the process.
        assert!(matches!(probe.try_wait(), Ok(None)), "pid {probe_pid}");
        let _ = probe.kill();
        let _ = probe.wait();
    }

    #[test]
    fn a_damaged_latest_checkpoint_names_the_older_ones_to_resume_from() {
        let dir = std::env::temp_dir().join(format!("ppl-train-gen-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let latest = RunCheckpoint::latest_path(&dir);
        std::fs::write(&latest, b"PPLRUN truncated").expect("write");
        let error = read_trainer(&dir, &PpoConfig::default()).expect_err("damaged");
        // Without older generations the error is the reader's own.
        let alone = with_older_generations(error, &dir).to_string();
        assert!(!alone.contains("older checkpoints"), "{alone}");
        std::fs::write(RunCheckpoint::generation_path(&latest, 1), b"x").expect("write");
        let error = read_trainer(&dir, &PpoConfig::default()).expect_err("damaged");
        let message = format!("{:#}", with_older_generations(error, &dir));
        assert!(message.contains("checkpoint.1.bin"), "{message}");
        assert!(message.contains("unusable"), "the cause stays: {message}");
        std::fs::remove_dir_all(&dir).ok();
    }

    /// `learner export` writes a policy that describes itself: its widths, the contract it
    /// must run under (the run's PD gains, the description's default pose) and where it came
    /// from (policy version, run id, the config's checksum).
    #[test]
    fn an_exported_policy_carries_its_contract_and_provenance() {
        let dir = std::env::temp_dir().join(format!("ppl-export-{}", std::process::id()));
        let mut config = RunConfig {
            network: NetworkConfig::small(),
            ..RunConfig::default()
        };
        config.run.output_dir = dir.display().to_string();
        config.run.name = "exported".to_owned();
        config.sim.kp_n_m_per_rad = 22.5;
        let trainer = PplTrainer::new(&config.network, &config.ppo, 3).expect("trainer");
        let checkpoint = RunCheckpoint {
            run_id: 0xab,
            iteration: 7,
            policy_version: 7,
            env_steps: 1000,
            wall_s: 1.0,
            trainer_state: trainer.checkpoint_bytes().expect("state"),
            training_state: TrainingState::default(),
        };
        std::fs::create_dir_all(run_dir(&config)).expect("run dir");
        checkpoint
            .write_atomically(&RunCheckpoint::latest_path(&run_dir(&config)))
            .expect("checkpoint");
        let out = dir.join("policy.safetensors");
        export_policy(&config, &out, ExportFormat::Safetensors).expect("export");
        let bytes = std::fs::read(&out).expect("exported");
        let policy = common::nn::PolicyNetworks::from_safetensors(&bytes).expect("loads");
        assert_eq!(policy.config(), &config.network);
        let metadata = common::nn::TensorFile::from_bytes(&bytes)
            .expect("file")
            .metadata;
        let contract = common::nn::PolicyContract::from_metadata(&metadata)
            .expect("valid")
            .expect("a contract");
        assert_eq!(contract, policy_contract(&config).expect("contract"));
        assert_eq!(contract.kp_n_m_per_rad, 22.5);
        let provenance = common::nn::PolicyProvenance::from_metadata(&metadata)
            .expect("valid")
            .expect("provenance");
        assert_eq!(provenance.policy_version, 7);
        assert_eq!(provenance.run_id, "00000000000000ab");
        let config_toml = toml::to_string(&config).expect("toml");
        assert_eq!(
            provenance.config_crc32,
            common::nn::PolicyProvenance::config_checksum(&config_toml)
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    /// A chunk as a worker would record it: frames of random observations, actions sampled
    /// from the acting policy, log-probs and means as the worker computes them.
    fn acted_chunk(trainer: &PplTrainer, num_envs: usize, num_steps: usize) -> TrajectoryChunk {
        let policy = trainer.to_policy_networks();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let frames = (num_steps + 1) * num_envs;
        let mut random =
            |len: usize| -> Vec<f32> { (0..len).map(|_| rng.random_range(-1.0..1.0)).collect() };
        let history = random(frames * HISTORY_DIM);
        let command = random(frames * COMMAND_DIM);
        let privileged = random(frames * PRIVILEGED_DIM);
        let noise = random(num_steps * num_envs * NUM_JOINTS);
        let mut workspace = PolicyWorkspace::new(&policy, num_envs);
        let mut actions = Vec::new();
        let mut action_mean = Vec::new();
        let mut log_prob = Vec::new();
        for step in 0..num_steps {
            let rows = step * num_envs..(step + 1) * num_envs;
            let frame_history = &history[rows.start * HISTORY_DIM..rows.end * HISTORY_DIM];
            let proprio: Vec<f32> = frame_history
                .chunks_exact(HISTORY_DIM)
                .flat_map(|h| h[HISTORY_DIM - PROPRIO_DIM..].to_vec())
                .collect();
            let output = policy.forward(
                frame_history,
                &proprio,
                &command[rows.start * COMMAND_DIM..rows.end * COMMAND_DIM],
                num_envs,
                &mut workspace,
            );
            for env in 0..num_envs {
                let mean = &output.action_mean[env * NUM_JOINTS..][..NUM_JOINTS];
                let action: Vec<f32> = mean
                    .iter()
                    .zip(&noise[(step * num_envs + env) * NUM_JOINTS..])
                    .map(|(m, n)| m + 0.3 * n)
                    .collect();
                log_prob.push(gaussian_log_prob(&action, mean, policy.log_std()));
                action_mean.extend_from_slice(mean);
                actions.extend(action);
            }
        }
        let transitions = num_steps * num_envs;
        TrajectoryChunk {
            num_envs: num_envs as u32,
            num_steps: num_steps as u32,
            ground_scan_dim: 0,
            space_scan_dim: 0,
            history,
            command,
            privileged,
            ground_scan: Vec::new(),
            space_scan: Vec::new(),
            next_proprio: vec![0.0; transitions * PROPRIO_DIM],
            actions,
            action_mean,
            action_std: policy.log_std().iter().map(|s| s.exp()).collect(),
            log_prob,
            rewards: vec![0.1; transitions],
            dones: vec![0; transitions],
            timeouts: vec![0; transitions],
            episodes: EpisodeStatistics::default(),
            curriculum: Default::default(),
            learner_incarnation: 0,
            worker_incarnation: 0,
        }
    }

    #[test]
    fn learner_and_worker_agree_on_the_acting_policy() {
        let network = NetworkConfig {
            proprio_encoder_hidden: vec![32],
            proprio_decoder_hidden: vec![16],
            ground_encoder_hidden: vec![16],
            space_encoder_hidden: vec![16],
            feature_encoder_hidden: vec![16],
            actor_hidden: vec![32],
            critic_hidden: vec![32],
            ..NetworkConfig::default()
        };
        let ppo = PpoConfig {
            epochs: 1,
            minibatches: 1,
            desired_kl: 0.0,
            ..PpoConfig::default()
        };
        let mut trainer = PplTrainer::new(&network, &ppo, 9).expect("trainer");
        let chunk = acted_chunk(&trainer, 4, 3);
        chunk.validate().expect("a consistent chunk");
        let batch = rollout_from_chunk(&chunk);
        let stats = trainer.update(&batch).expect("update");
        // Measured before the first (and only) step: the learner's policy is the worker's.
        assert!(
            stats.approx_kl.abs() < 1e-6,
            "KL {} between identical policies",
            stats.approx_kl
        );
        assert_eq!(stats.clip_fraction, 0.0);
    }
}
