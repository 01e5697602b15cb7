//! The learner benchmark behind `learner bench --json` (issue 4): one full PPO update at the
//! SPEC §4 sizes, batched policy inference and the GEMM the layers run on.
//!
//! - `ppo_update_samples_per_s`: samples × epochs / seconds of one update over 2048 × 24
//!   transitions (default networks and PPO settings in f32, the trainer's two threads); the update
//!   includes the critic pass over the batch and GAE;
//! - `update_s`: that update's wall time;
//! - `inference_us_batch64`: estimator + actor forward for 64 envs on one thread, µs;
//! - `gemm_gflops`: `[4096, 512] · [512, 256]` f32 split by rows across two threads;
//! - `crawl_learn_s`: one update of a crawl-preset batch (1024 × 24 transitions with both
//!   scan halves): the learning half of a local-mode crawl iteration;
//!   `crawl_learn_s_symmetry`: the same with `ppo.symmetry_augmentation` (twice the samples);
//!   `crawl_learn_s_mirror_loss`: the same with `ppo.mirror_loss_coef = 1` (one more actor
//!   and estimator pass per minibatch); `crawl_learn_s_canonical`: the same with
//!   `network.mirror_canonicalization`, the batch mirrored in place first
//!   (`crawl_canonicalize_s` of it);
//! - with `ppo.precision = "bf16"` (issue 17): `ppo_update_samples_per_s_bf16`,
//!   `update_s_bf16`, `crawl_learn_s_bf16` and `gemm_gflops_bf16`, the same measurements with
//!   bf16 operands; `bf16_kernel` says what ran them (`"avx512_bf16"`, or `"f32_fallback"` on
//!   a CPU without bf16 instructions, where the figures repeat f32's);
//! - `f32_kernel`: what ran the f32 figures (`"avx2"`, the project's kernel on a CPU with AVX2
//!   and no AVX-512, or `"faer"`); where it is `"avx2"`, `ppo_update_samples_per_s_faer`,
//!   `update_s_faer`, `crawl_learn_s_faer` and `gemm_gflops_faer` repeat the update, the crawl
//!   update and the GEMM on faer's kernels, the anchor, each in turn with the same figure on
//!   the kernel (`*_paired`), best of two rounds (null elsewhere).
//!
//! The batch is synthetic (seeded, in the value ranges of real observations): timing does
//! not depend on the values.

use crate::buffer::RolloutBatch;
use crate::ppo::{ComputeOptions, PplTrainer};
use common::config::{
    F32Kernels, NetworkConfig, PpoConfig, Precision, PrivilegedView, TerrainEncoder,
};
use common::nn::matrix::{
    bf16_native, f32_avx2_kernel_runs, gemm, row_major, row_major_mut, set_thread_gemm_mode,
    GemmMode,
};
use common::nn::{Network, PolicyWorkspace, PplLayout, POLAR_SCAN_DIMS};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

/// Environments of the benchmark batch.
pub const BENCH_ENVS: usize = 2048;
/// Steps per env of the benchmark batch.
pub const BENCH_STEPS: usize = 24;
/// Environments of the crawl-iteration figure: 1024 × 24 = 24,576, the crawl preset's
/// `ppo.batch_env_steps`.
pub const CRAWL_ENVS: usize = 1024;

/// A seeded synthetic rollout of `num_envs × num_steps` transitions with polar scans.
pub fn synthetic_batch(num_envs: usize, num_steps: usize, seed: u64) -> RolloutBatch {
    synthetic_batch_with_scan_dims(num_envs, num_steps, seed, POLAR_SCAN_DIMS)
}

/// [`synthetic_batch`] with a privileged view of `scan_dims` values per row (ground, space).
pub fn synthetic_batch_with_scan_dims(
    num_envs: usize,
    num_steps: usize,
    seed: u64,
    scan_dims: (usize, usize),
) -> RolloutBatch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut batch = RolloutBatch::zeros_with_scan_dims(num_envs, num_steps, scan_dims);
    let mut fill = |values: &mut [f32], low: f32, high: f32| {
        values
            .iter_mut()
            .for_each(|v| *v = rng.random_range(low..high))
    };
    fill(&mut batch.history, -1.0, 1.0);
    fill(&mut batch.proprio, -1.0, 1.0);
    fill(&mut batch.command, -1.0, 1.0);
    fill(&mut batch.privileged, 0.0, 1.0);
    fill(&mut batch.ground_scan, 0.1, 1.0);
    fill(&mut batch.space_scan, 0.1, 1.0);
    fill(&mut batch.actions, -1.5, 1.5);
    fill(&mut batch.action_means, -0.5, 0.5);
    fill(&mut batch.action_log_probs, -20.0, -14.0);
    fill(&mut batch.rewards, -0.1, 0.1);
    fill(&mut batch.next_proprio, -1.0, 1.0);
    fill(&mut batch.bootstrap.proprio, -1.0, 1.0);
    fill(&mut batch.bootstrap.ground_scan, 0.1, 1.0);
    fill(&mut batch.bootstrap.space_scan, 0.1, 1.0);
    for (i, done) in batch.dones.iter_mut().enumerate() {
        *done = i % 997 == 0;
    }
    batch
}

/// FLOPs of one sample's forward and backward through all networks (2 per MAC; the
/// input-gradient GEMM is skipped for the networks fed by data).
pub fn flops_per_sample(config: &NetworkConfig) -> f64 {
    let layout = PplLayout::new(config);
    let mut macs = 0usize;
    for network in Network::ALL {
        let shape = layout.shape(network);
        let forward = shape.forward_macs();
        let first = shape.layer_dims(0);
        let skips_input_grad = matches!(
            network,
            Network::Estimator | Network::GroundEncoder | Network::SpaceEncoder
        );
        macs += 3 * forward
            - if skips_input_grad {
                first.0 * first.1
            } else {
                0
            };
    }
    2.0 * macs as f64
}

/// Runs the benchmark and returns its JSON object.
///
/// # Errors
/// If the trainer's thread pool cannot start or an update fails.
pub fn run_bench() -> anyhow::Result<serde_json::Value> {
    // The f32 figures are f32 whatever the default precision (the bf16 ones follow below).
    let (network, config, compute) = paper_f32_setup();
    let mut trainer = PplTrainer::with_compute(&network, &config, 1, compute)?;
    let batch = synthetic_batch(BENCH_ENVS, BENCH_STEPS, 2);
    // On stderr, so that the figures and the JSON line on stdout stay as they are.
    let progress = common::cli::Progress::new(
        "bench: warm-up, update, inference, GEMM, crawl update, with symmetry, mirror loss, bf16, faer",
        9,
    );
    // The first update sizes every workspace; the second is the measurement.
    let warm_up = trainer.update(&batch)?;
    progress.set(1);
    let (update_s, stats) = timed_update(&mut trainer, &batch)?;
    progress.set(2);
    let sample_passes =
        (batch.len() / config.minibatches * config.minibatches * config.epochs) as f64;
    let samples_per_s = sample_passes / update_s;
    let update_gflops = sample_passes * flops_per_sample(&network) / update_s / 1e9;

    // Inference: 64 envs, estimator + actor, this thread.
    let policy = trainer.to_policy_networks();
    let envs = 64;
    let mut workspace = PolicyWorkspace::new(&policy, envs);
    let history = &batch.history[..envs * common::layout::HISTORY_DIM];
    let proprio = &batch.proprio[..envs * common::layout::PROPRIO_DIM];
    let command = &batch.command[..envs * common::layout::COMMAND_DIM];
    for _ in 0..50 {
        policy.forward(history, proprio, command, envs, &mut workspace);
    }
    let repetitions = 2000;
    let started = Instant::now();
    let mut checksum = 0.0_f32;
    for _ in 0..repetitions {
        checksum += policy
            .forward(history, proprio, command, envs, &mut workspace)
            .action_mean[0];
    }
    let inference_us = started.elapsed().as_secs_f64() * 1e6 / f64::from(repetitions);
    progress.set(3);

    let gemm_gflops = gemm_benchmark(compute.threads, GemmMode::F32)?;
    progress.set(4);

    // A local-mode crawl iteration's learning: one update of a crawl batch (24,576 env
    // steps with both scan halves, paper sizes), workspaces already sized; then the same
    // with symmetry augmentation (twice the samples), after its own warm-up.
    let crawl_batch = synthetic_batch(CRAWL_ENVS, BENCH_STEPS, 3);
    let (crawl_learn_s, _) = timed_update(&mut trainer, &crawl_batch)?;
    progress.set(5);
    // A variant of the PPO settings: its own trainer, warmed up on the crawl batch.
    let warmed_up = |variant: PpoConfig| -> anyhow::Result<PplTrainer> {
        let mut trainer = PplTrainer::with_compute(&network, &variant, 1, compute)?;
        trainer.update(&crawl_batch)?;
        Ok(trainer)
    };
    let mut symmetric = warmed_up(PpoConfig {
        symmetry_augmentation: true,
        ..config.clone()
    })?;
    let (crawl_learn_s_symmetry, _) = timed_update(&mut symmetric, &crawl_batch)?;
    progress.set(6);
    let mut mirrored = warmed_up(PpoConfig {
        mirror_loss_coef: 1.0,
        ..config.clone()
    })?;
    let (crawl_learn_s_mirror_loss, _) = timed_update(&mut mirrored, &crawl_batch)?;
    // Canonicalized networks: the batch mirrored into the left half first, in place as the
    // training loop does, then the same update.
    let mut canonical = PplTrainer::with_compute(
        &NetworkConfig {
            mirror_canonicalization: true,
            ..network.clone()
        },
        &config,
        1,
        compute,
    )?;
    canonical.update(&crawl_batch)?;
    let mut canonical_batch = crawl_batch.clone();
    let started = Instant::now();
    canonical_batch.canonicalize_in_place(canonical.mirror())?;
    let canonicalize_s = started.elapsed().as_secs_f64();
    let (canonical_update_s, _) = timed_update(&mut canonical, &canonical_batch)?;
    let crawl_learn_s_canonical = canonicalize_s + canonical_update_s;
    progress.set(7);

    // The same update, crawl update and GEMM with bf16 operands.
    let bf16_config = PpoConfig {
        precision: Precision::Bf16,
        ..config.clone()
    };
    let mut bf16_trainer = PplTrainer::with_compute(&network, &bf16_config, 1, compute)?;
    bf16_trainer.update(&batch)?;
    let (update_s_bf16, _) = timed_update(&mut bf16_trainer, &batch)?;
    let (crawl_learn_s_bf16, _) = timed_update(&mut bf16_trainer, &crawl_batch)?;
    let gemm_gflops_bf16 = gemm_benchmark(compute.threads, GemmMode::Bf16)?;
    let bf16_kernel = if bf16_native() {
        "avx512_bf16"
    } else {
        "f32_fallback"
    };
    progress.set(8);

    // Where the AVX2 kernel runs the f32 figures above: the same update, crawl update and
    // GEMM on faer's kernels, the anchor it is measured against.
    let faer = if f32_avx2_kernel_runs() {
        let faer_config = PpoConfig {
            f32_kernels: F32Kernels::Faer,
            ..config.clone()
        };
        let mut faer_trainer = PplTrainer::with_compute(&network, &faer_config, 1, compute)?;
        faer_trainer.update(&batch)?;
        // Interleaved with the kernel's own, the faster of two rounds each: this machine's
        // speed drifts between minutes, and figures taken minutes apart compare the minutes.
        let mut paired = Paired::default();
        for _ in 0..2 {
            paired.update_s = paired.update_s.min(timed_update(&mut trainer, &batch)?.0);
            paired.update_s_faer = paired
                .update_s_faer
                .min(timed_update(&mut faer_trainer, &batch)?.0);
            paired.crawl_learn_s = paired
                .crawl_learn_s
                .min(timed_update(&mut trainer, &crawl_batch)?.0);
            paired.crawl_learn_s_faer = paired
                .crawl_learn_s_faer
                .min(timed_update(&mut faer_trainer, &crawl_batch)?.0);
            paired.gemm_gflops = paired
                .gemm_gflops
                .max(gemm_benchmark(compute.threads, GemmMode::F32)?);
            paired.gemm_gflops_faer = paired
                .gemm_gflops_faer
                .max(gemm_benchmark(compute.threads, GemmMode::F32Faer)?);
        }
        Some(paired)
    } else {
        None
    };
    progress.set(9);
    progress.finish();
    Ok(serde_json::json!({
        "ppo_update_samples_per_s": samples_per_s,
        "update_s": update_s,
        "warm_up_update_s": warm_up.update_s,
        "update_gflops": update_gflops,
        "flops_per_sample": flops_per_sample(&network),
        "samples": batch.len(),
        "epochs": config.epochs,
        "minibatches": config.minibatches,
        "threads": compute.threads,
        "chunks_per_thread": compute.chunks_per_thread,
        "inference_us_batch64": inference_us,
        "gemm_gflops": gemm_gflops,
        "crawl_learn_s": crawl_learn_s,
        "crawl_learn_s_symmetry": crawl_learn_s_symmetry,
        "crawl_learn_s_mirror_loss": crawl_learn_s_mirror_loss,
        "crawl_learn_s_canonical": crawl_learn_s_canonical,
        "crawl_canonicalize_s": canonicalize_s,
        "ppo_update_samples_per_s_bf16": sample_passes / update_s_bf16,
        "update_s_bf16": update_s_bf16,
        "crawl_learn_s_bf16": crawl_learn_s_bf16,
        "gemm_gflops_bf16": gemm_gflops_bf16,
        "bf16_kernel": bf16_kernel,
        "f32_kernel": if f32_avx2_kernel_runs() { "avx2" } else { "faer" },
        "ppo_update_samples_per_s_faer": faer.map(|paired| sample_passes / paired.update_s_faer),
        "update_s_faer": faer.map(|paired| paired.update_s_faer),
        "crawl_learn_s_faer": faer.map(|paired| paired.crawl_learn_s_faer),
        "gemm_gflops_faer": faer.map(|paired| paired.gemm_gflops_faer),
        "ppo_update_samples_per_s_paired": faer.map(|paired| sample_passes / paired.update_s),
        "update_s_paired": faer.map(|paired| paired.update_s),
        "crawl_learn_s_paired": faer.map(|paired| paired.crawl_learn_s),
        "gemm_gflops_paired": faer.map(|paired| paired.gemm_gflops),
        "crawl_batch_env_steps": crawl_batch.len(),
        "final_total_loss": stats.total_loss,
        "inference_checksum": checksum,
    }))
}

/// The AVX2 kernel's figures and faer's, measured in turn (best of two rounds each).
#[derive(Debug, Clone, Copy)]
struct Paired {
    update_s: f64,
    update_s_faer: f64,
    crawl_learn_s: f64,
    crawl_learn_s_faer: f64,
    gemm_gflops: f64,
    gemm_gflops_faer: f64,
}

impl Default for Paired {
    fn default() -> Self {
        Self {
            update_s: f64::INFINITY,
            update_s_faer: f64::INFINITY,
            crawl_learn_s: f64::INFINITY,
            crawl_learn_s_faer: f64::INFINITY,
            gemm_gflops: 0.0,
            gemm_gflops_faer: 0.0,
        }
    }
}

/// The benchmarks' setting: the paper's network sizes, default PPO settings in f32, the
/// trainer's default compute options.
fn paper_f32_setup() -> (NetworkConfig, PpoConfig, ComputeOptions) {
    let config = PpoConfig {
        precision: Precision::F32,
        ..PpoConfig::default()
    };
    (NetworkConfig::paper(), config, ComputeOptions::default())
}

/// Environments and policy steps of the variants' collection benchmark (one worker core).
const VARIANT_BENCH_ENVS: usize = 64;
const VARIANT_BENCH_POLICY_STEPS: usize = 200;

/// The paper's seven variants (Fig. 5), each as its privileged view, whether it has
/// the collision estimator and its scan encoders' kind: (name, view, collision estimator,
/// encoders).
const VARIANTS: [(&str, PrivilegedView, bool, TerrainEncoder); 7] = [
    (
        "PPL",
        PrivilegedView::PolarPointCloud,
        true,
        TerrainEncoder::Mlp,
    ),
    (
        "baseline",
        PrivilegedView::ElevationMap,
        false,
        TerrainEncoder::Mlp,
    ),
    (
        "PPL w/o PCS",
        PrivilegedView::ElevationMap,
        true,
        TerrainEncoder::Mlp,
    ),
    (
        "PPL w/o CE",
        PrivilegedView::PolarPointCloud,
        false,
        TerrainEncoder::Mlp,
    ),
    (
        "PPL w/o PCT",
        PrivilegedView::CartesianPointCloud,
        true,
        TerrainEncoder::Mlp,
    ),
    (
        "PPL w/o MLP",
        PrivilegedView::CartesianPointCloud,
        true,
        TerrainEncoder::PointNet,
    ),
    (
        "DIS",
        PrivilegedView::DepthImages,
        true,
        TerrainEncoder::Cnn,
    ),
];

/// `learner bench --variants` (issue 18, the paper's Fig. 5B on this machine): per variant,
/// the collection time of one crawl batch (24,576 env steps) on one worker core
/// (`actor_worker`'s crawl-mix environment benchmark with the variant's view, levels 0–9,
/// no domain randomization; measured once per view, since the variants of one view simulate
/// alike), the learning time of one update of such a batch (paper sizes, f32, the trainer's
/// two threads, after a warm-up update), and their sum.
///
/// # Errors
/// If a trainer cannot start or an update fails.
pub fn run_variants_bench() -> anyhow::Result<serde_json::Value> {
    let (network, config, compute) = paper_f32_setup();
    let progress = common::cli::Progress::new(
        "bench: per variant, collection then learning",
        (PrivilegedView::ALL.len() + VARIANTS.len()) as u64,
    );
    let mut env_steps_per_s = std::collections::BTreeMap::new();
    for view in PrivilegedView::ALL {
        let rate = actor_worker::env::env_steps_per_s_crawl_view(
            VARIANT_BENCH_ENVS,
            VARIANT_BENCH_POLICY_STEPS,
            7,
            view,
        );
        env_steps_per_s.insert(view.half_dims(), rate);
        progress.set(env_steps_per_s.len() as u64);
    }
    let mut figures = serde_json::Map::new();
    for (i, (variant, view, collision_estimator, terrain_encoder)) in
        VARIANTS.into_iter().enumerate()
    {
        let config = PpoConfig {
            collision_estimator,
            ..config.clone()
        };
        // The paper preset's widths; w/o MLP's PointNet and DIS's CNN are the preset's too
        // (config/crawl.toml).
        let network = NetworkConfig {
            terrain_encoder,
            ..network.clone()
        };
        let batch = synthetic_batch_with_scan_dims(CRAWL_ENVS, BENCH_STEPS, 3, view.half_dims());
        let layout = PplLayout::with_scan_dims(&network, view.half_dims());
        let mut trainer = PplTrainer::with_layout(layout, &config, 1, compute)?;
        trainer.update(&batch)?;
        let (learn_s, _) = timed_update(&mut trainer, &batch)?;
        progress.set((PrivilegedView::ALL.len() + i + 1) as u64);
        let rate = env_steps_per_s
            .get(&view.half_dims())
            .copied()
            .unwrap_or_default();
        let collect_s = batch.len() as f64 / rate.max(1e-9);
        figures.insert(
            variant.to_owned(),
            serde_json::json!({
                "privileged_view": view,
                "collision_estimator": collision_estimator,
                "terrain_encoder": terrain_encoder,
                "scan_values_per_step": view.half_dims().0 + view.half_dims().1,
                "env_steps_per_s_one_core": rate,
                "collect_s": collect_s,
                "learn_s": learn_s,
                "iteration_s": collect_s + learn_s,
            }),
        );
    }
    progress.finish();
    figures.insert(
        "batch_env_steps".into(),
        serde_json::json!(CRAWL_ENVS * BENCH_STEPS),
    );
    Ok(serde_json::Value::Object(figures))
}

/// Wall seconds of one update of `batch` (workspaces already sized by an earlier one), and
/// its statistics.
fn timed_update(
    trainer: &mut PplTrainer,
    batch: &RolloutBatch,
) -> anyhow::Result<(f64, crate::ppo::UpdateStats)> {
    let started = Instant::now();
    let stats = trainer.update(batch)?;
    Ok((started.elapsed().as_secs_f64(), stats))
}

/// GFLOP/s of `[4096, 512] · [512, 256]` in `mode`, rows split across `threads` threads.
fn gemm_benchmark(threads: usize, mode: GemmMode) -> anyhow::Result<f64> {
    let (m, k, n) = (4096, 512, 256);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .start_handler(move |_| set_thread_gemm_mode(mode))
        .build()?;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let lhs: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0..1.0)).collect();
    let weight: Vec<f32> = (0..n * k).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut out = vec![0.0_f32; m * n];
    let rows_per_thread = m.div_ceil(threads);
    let run = |out: &mut [f32]| {
        pool.install(|| {
            use rayon::prelude::*;
            out.par_chunks_mut(rows_per_thread * n)
                .enumerate()
                .for_each(|(i, out)| {
                    let rows = out.len() / n;
                    let lhs = &lhs[i * rows_per_thread * k..][..rows * k];
                    gemm(
                        row_major_mut(out, rows, n),
                        row_major(lhs, rows, k),
                        row_major(&weight, n, k).transpose(),
                        false,
                    );
                });
        });
    };
    for _ in 0..5 {
        run(&mut out);
    }
    let repetitions = 50;
    let started = Instant::now();
    for _ in 0..repetitions {
        run(&mut out);
    }
    let seconds = started.elapsed().as_secs_f64() / f64::from(repetitions);
    Ok(2.0 * (m * k * n) as f64 / seconds / 1e9)
}
