//! Estimator diagnostics, the paper's Fig. 6 (issue 8 §3): a scripted course through five
//! terrains; true vs estimated collision states, the norm ratio ‖ẑ‖/‖z_l‖ and the cosine
//! of (ẑ, z_l) over time with mean, std and extremes, and t-SNE embeddings of z_l (Fig. 6C)
//! and ẑ (Fig. 7F) coloured by terrain.
//!
//! The course runs as one segment per terrain, in order: `robots` Go2s on their own copy of
//! the terrain at `difficulty` (Table III parameters drawn per robot), walking forward at
//! `speed_m_s`, heading held, the policy acting deterministically, no domain randomization.
//! A robot contributes samples until its base passes the end of its course
//! ([`crate::terrain::TerrainCourse::length_m`]), its episode ends, or the segment's
//! `segment_s` run out. Robot 0 of every segment, joined in course order, is the time
//! trace of the plots (the paper's one robot crossing five terrains); the statistics use
//! every robot. z_l comes from the full networks (scan encoders and feature encoder, eq. 7)
//! on the same step's privileged scans, so this needs a training checkpoint, not the
//! exported policy.

pub mod tsne;

use crate::env::{BatchedEnv, EnvError};
use crate::offline::eval::{act_deterministically, pinned_sim_config, EvalError};
use crate::sim::RobotDescription;
use crate::terrain::{TerrainCourse, TerrainKind, Traversal};
use common::config::RunConfig;
use common::layout::{
    COLLISION_DIM, COLLISION_NAMES, ESTIMATE_COLLISION_LOGITS, ESTIMATE_DIM, ESTIMATE_LATENT,
    LATENT_DIM, NUM_JOINTS, POLICY_DT_S, PRIVILEGED_COLLISION, PRIVILEGED_DIM,
};
use common::nn::{
    Network, PolicyWorkspace, PplNetworks, ProprioNormalizer, TerrainLatentWorkspace,
};
use common::plot::{lines_panel, scatter_panel, Canvas, FontVec, PngWriteError};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::path::{Path, PathBuf};
use tsne::{TsneError, TsneOptions};

/// The default scripted course: five Table II terrains, easy to crawl-only.
pub const DEFAULT_COURSE: [TerrainKind; 5] = [
    TerrainKind::SlopeUp,
    TerrainKind::StairsUp,
    TerrainKind::FlatTunnel,
    TerrainKind::StairsTunnelUp,
    TerrainKind::StairsTunnelDown,
];

/// Why the diagnostics could not run.
#[derive(Debug, thiserror::Error)]
pub enum DiagnoseError {
    /// Nothing to run.
    #[error("nothing to diagnose: {0}")]
    Empty(&'static str),
    /// The networks' scan encoders do not take the configured privileged view.
    #[error(
        "the scan encoders take {expected:?} values per half, the configured view gives \
         {actual:?}: run with the polar point cloud the networks were trained on"
    )]
    ViewMismatch {
        /// (ground, space) encoder inputs.
        expected: (usize, usize),
        /// (ground, space) scan values of the env.
        actual: (usize, usize),
    },
    /// Building or stepping the environments, or the policy.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// The t-SNE embedding.
    #[error(transparent)]
    Tsne(#[from] TsneError),
}

impl From<EnvError> for DiagnoseError {
    fn from(error: EnvError) -> Self {
        Self::Eval(EvalError::Env(error))
    }
}

/// What to run.
#[derive(Debug, Clone, PartialEq)]
pub struct DiagnoseOptions {
    /// The terrains, in course order.
    pub course: Vec<TerrainKind>,
    /// Curriculum difficulty of every terrain, 0 (easiest) … 1 (hardest of Table II).
    pub difficulty: f32,
    /// Robots per terrain (statistics); robot 0 is the trace.
    pub robots: usize,
    /// Longest time on one terrain (s).
    pub segment_s: f32,
    /// Commanded forward speed (m/s).
    pub speed_m_s: f32,
    /// Seed of the courses.
    pub seed: u64,
    /// At most this many trace steps go into each t-SNE (evenly subsampled): exact t-SNE
    /// is O(n²).
    pub tsne_points: usize,
    /// t-SNE perplexity.
    pub tsne_perplexity: f64,
}

impl Default for DiagnoseOptions {
    /// Five terrains at mid difficulty, 16 robots, 10 s each, 0.5 m/s, 1000 t-SNE points.
    fn default() -> Self {
        Self {
            course: DEFAULT_COURSE.to_vec(),
            difficulty: 0.5,
            robots: 16,
            segment_s: 10.0,
            speed_m_s: 0.5,
            seed: 1,
            tsne_points: 1000,
            tsne_perplexity: 30.0,
        }
    }
}

/// Mean, standard deviation and extremes of a series.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Summary {
    /// Mean.
    pub mean: f64,
    /// Population standard deviation.
    pub std: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
}

impl Summary {
    /// The summary of `values` (NaN fields when empty).
    pub fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Self {
                mean: f64::NAN,
                std: f64::NAN,
                min: f64::NAN,
                max: f64::NAN,
            };
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let variance = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        Self {
            mean,
            std: variance.sqrt(),
            min: values.iter().copied().fold(f64::INFINITY, f64::min),
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

/// The estimator against the truth on one terrain (or on all).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TerrainDiagnostics {
    /// Terrain name (`all` for the whole course).
    pub terrain: String,
    /// Robot steps measured.
    pub samples: usize,
    /// ‖ẑ‖ / ‖z_l‖ (paper: 0.9980 ± 0.0086 over its five terrains).
    pub norm_ratio: Summary,
    /// cos(ẑ, z_l) (paper: 0.9977 ± 0.0018, min 0.982).
    pub cosine: Summary,
    /// Per body part ([`COLLISION_NAMES`]): share of steps on which the thresholded
    /// estimate sigmoid(ĉ) > 0.5 equals the true collision state.
    pub collision_accuracy: Vec<(String, f64)>,
    /// Per body part: share of steps in collision (how much there was to detect).
    pub collision_rate: Vec<(String, f64)>,
    /// Per body part: mean sigmoid(ĉ) over the steps in collision, and over the steps
    /// without (paper Fig. 6B: higher during collision than without). Accuracy alone hides
    /// a head that never says "contact" when contacts are rare; NaN where a part has no
    /// steps of that kind.
    pub collision_estimate_in_contact: Vec<(String, f64)>,
    /// Per body part: mean sigmoid(ĉ) over the steps without collision.
    pub collision_estimate_free: Vec<(String, f64)>,
}

/// One step of the trace robot.
#[derive(Debug, Clone, PartialEq)]
pub struct TraceStep {
    /// Time since the start of the course (s).
    pub time_s: f64,
    /// Index into [`DiagnoseOptions::course`].
    pub terrain: usize,
    /// True collision states c.
    pub collision: [f32; COLLISION_DIM],
    /// Estimated probabilities sigmoid(ĉ).
    pub collision_estimate: [f32; COLLISION_DIM],
    /// ‖ẑ‖ / ‖z_l‖.
    pub norm_ratio: f64,
    /// cos(ẑ, z_l).
    pub cosine: f64,
    /// z_l.
    pub latent: [f32; LATENT_DIM],
    /// ẑ.
    pub latent_estimate: [f32; LATENT_DIM],
}

/// The diagnostics of a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DiagnoseReport {
    /// Course terrains in order.
    pub course: Vec<String>,
    /// Difficulty of every terrain.
    pub difficulty: f32,
    /// Robots per terrain.
    pub robots: usize,
    /// Longest time per terrain (s).
    pub segment_s: f32,
    /// Commanded speed (m/s).
    pub speed_m_s: f32,
    /// Seed.
    pub seed: u64,
    /// One entry per terrain, then `all`.
    pub terrains: Vec<TerrainDiagnostics>,
    /// KL(P‖Q) of the z_l and ẑ t-SNE embeddings.
    pub tsne_kl_divergence: [f64; 2],
    /// The trace robot's steps.
    #[serde(skip)]
    pub trace: Vec<TraceStep>,
    /// 2-D t-SNE of z_l at the subsampled trace steps: (trace index, point).
    #[serde(skip)]
    pub tsne_latent: Vec<(usize, [f64; 2])>,
    /// The same for ẑ.
    #[serde(skip)]
    pub tsne_estimate: Vec<(usize, [f64; 2])>,
}

/// ‖a‖/‖b‖ and cos(a, b).
fn norm_ratio_and_cosine(estimate: &[f32], truth: &[f32]) -> (f64, f64) {
    let (mut aa, mut bb, mut ab) = (0.0_f64, 0.0_f64, 0.0_f64);
    for (&a, &b) in estimate.iter().zip(truth) {
        let (a, b) = (f64::from(a), f64::from(b));
        aa += a * a;
        bb += b * b;
        ab += a * b;
    }
    let (na, nb) = (aa.sqrt(), bb.sqrt());
    (na / nb.max(1e-12), ab / (na * nb).max(1e-12))
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Per-terrain accumulator.
#[derive(Default)]
struct Tally {
    ratios: Vec<f64>,
    cosines: Vec<f64>,
    correct: [usize; COLLISION_DIM],
    colliding: [usize; COLLISION_DIM],
    /// Sums of sigmoid(ĉ) over the steps in collision and over those without.
    estimate_in_contact: [f64; COLLISION_DIM],
    estimate_free: [f64; COLLISION_DIM],
}

impl Tally {
    fn add(&mut self, collision: &[f32], estimate: &[f32], ratio: f64, cosine: f64) {
        self.ratios.push(ratio);
        self.cosines.push(cosine);
        for part in 0..COLLISION_DIM {
            let truth = collision[part] > 0.5;
            self.colliding[part] += usize::from(truth);
            self.correct[part] += usize::from((estimate[part] > 0.5) == truth);
            let sums = if truth {
                &mut self.estimate_in_contact
            } else {
                &mut self.estimate_free
            };
            sums[part] += f64::from(estimate[part]);
        }
    }

    fn merge(&mut self, other: &Tally) {
        self.ratios.extend(&other.ratios);
        self.cosines.extend(&other.cosines);
        for part in 0..COLLISION_DIM {
            self.correct[part] += other.correct[part];
            self.colliding[part] += other.colliding[part];
            self.estimate_in_contact[part] += other.estimate_in_contact[part];
            self.estimate_free[part] += other.estimate_free[part];
        }
    }

    fn finish(&self, terrain: String) -> TerrainDiagnostics {
        let n = self.ratios.len().max(1) as f64;
        let per_part = |counts: &[usize; COLLISION_DIM]| {
            COLLISION_NAMES
                .iter()
                .zip(counts)
                .map(|(name, count)| ((*name).to_owned(), *count as f64 / n))
                .collect()
        };
        TerrainDiagnostics {
            terrain,
            samples: self.ratios.len(),
            norm_ratio: Summary::of(&self.ratios),
            cosine: Summary::of(&self.cosines),
            collision_accuracy: per_part(&self.correct),
            collision_rate: per_part(&self.colliding),
            collision_estimate_in_contact: self.mean_estimates(&self.estimate_in_contact, true),
            collision_estimate_free: self.mean_estimates(&self.estimate_free, false),
        }
    }

    /// Per part, `sums` over the steps in collision (`in_contact`) or without, as means.
    fn mean_estimates(&self, sums: &[f64; COLLISION_DIM], in_contact: bool) -> Vec<(String, f64)> {
        let steps = self.ratios.len();
        COLLISION_NAMES
            .iter()
            .enumerate()
            .map(|(part, name)| {
                let count = if in_contact {
                    self.colliding[part]
                } else {
                    steps - self.colliding[part]
                };
                let mean = if count == 0 {
                    f64::NAN
                } else {
                    sums[part] / count as f64
                };
                ((*name).to_owned(), mean)
            })
            .collect()
    }
}

/// `robots` envs, each pinned forward on its own course of `kind` at `difficulty`.
fn segment_env(
    config: &RunConfig,
    robot: &RobotDescription,
    kind: TerrainKind,
    options: &DiagnoseOptions,
    seed: u64,
) -> Result<(BatchedEnv, Vec<f32>), DiagnoseError> {
    let sim = pinned_sim_config(config, options.segment_s);
    let mut env = BatchedEnv::new(options.robots, &sim, &config.reward, robot, seed)?;
    let mut ends_m = Vec::with_capacity(options.robots);
    for index in 0..options.robots {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(1_000_000 + index as u64);
        let course = TerrainCourse::generate_at_difficulty(kind, options.difficulty, &mut rng);
        ends_m.push(course.length_m);
        env.pin_course(index, course, Traversal::Forward, options.speed_m_s)?;
    }
    Ok((env, ends_m))
}

/// Runs the course and the t-SNE embeddings; `progress(done, total)` after each terrain.
///
/// # Errors
/// [`DiagnoseError`] for an empty course, networks whose encoders do not fit the configured
/// view, a failing environment or policy, or a t-SNE on too few steps.
pub fn run_diagnostics(
    networks: &PplNetworks<f32>,
    normalizer: Option<ProprioNormalizer>,
    config: &RunConfig,
    robot: &RobotDescription,
    options: &DiagnoseOptions,
    mut progress: impl FnMut(usize, usize),
) -> Result<DiagnoseReport, DiagnoseError> {
    if options.course.is_empty() {
        return Err(DiagnoseError::Empty("no terrains"));
    }
    if options.robots == 0 {
        return Err(DiagnoseError::Empty("no robots"));
    }
    let policy = networks.to_policy_networks(normalizer);
    let expected = (
        networks
            .layout()
            .encoder(Network::GroundEncoder)
            .input_dim(),
        networks.layout().encoder(Network::SpaceEncoder).input_dim(),
    );
    let n = options.robots;
    let steps = (options.segment_s / POLICY_DT_S).round() as usize;
    let mut policy_workspace = PolicyWorkspace::new(&policy, n);
    let mut latent_workspace = TerrainLatentWorkspace::default();
    let mut actions = vec![0.0_f32; n * NUM_JOINTS];
    let mut tallies: Vec<Tally> = Vec::with_capacity(options.course.len());
    let mut trace = Vec::new();
    let mut time_s = 0.0_f64;
    for (segment, &kind) in options.course.iter().enumerate() {
        let seed = options.seed.wrapping_add(segment as u64);
        let (mut env, ends_m) = segment_env(config, robot, kind, options, seed)?;
        if env.scan_dims() != expected {
            return Err(DiagnoseError::ViewMismatch {
                expected,
                actual: env.scan_dims(),
            });
        }
        let mut tally = Tally::default();
        let mut active = vec![true; n];
        for _ in 0..steps {
            let estimate =
                act_deterministically(&policy, &env, &mut policy_workspace, &mut actions)?;
            let output = env.output();
            let latent = networks.terrain_latent(
                output.ground_scan,
                output.space_scan,
                n,
                &mut latent_workspace,
            );
            for index in (0..n).filter(|&i| active[i]) {
                let e = &estimate[index * ESTIMATE_DIM..][..ESTIMATE_DIM];
                let z_l = &latent[index * LATENT_DIM..][..LATENT_DIM];
                let collision = &output.privileged[index * PRIVILEGED_DIM..][PRIVILEGED_COLLISION];
                let mut collision_estimate = [0.0_f32; COLLISION_DIM];
                for (p, &logit) in collision_estimate
                    .iter_mut()
                    .zip(&e[ESTIMATE_COLLISION_LOGITS])
                {
                    *p = sigmoid(logit);
                }
                let (ratio, cosine) = norm_ratio_and_cosine(&e[ESTIMATE_LATENT], z_l);
                tally.add(collision, &collision_estimate, ratio, cosine);
                if index == 0 {
                    let mut step = TraceStep {
                        time_s,
                        terrain: segment,
                        collision: [0.0; COLLISION_DIM],
                        collision_estimate,
                        norm_ratio: ratio,
                        cosine,
                        latent: [0.0; LATENT_DIM],
                        latent_estimate: [0.0; LATENT_DIM],
                    };
                    step.collision.copy_from_slice(collision);
                    step.latent.copy_from_slice(z_l);
                    step.latent_estimate.copy_from_slice(&e[ESTIMATE_LATENT]);
                    trace.push(step);
                }
            }
            if active[0] {
                time_s += f64::from(POLICY_DT_S);
            }
            let output = env.step(&actions)?;
            let dones = output.dones.to_vec();
            for index in 0..n {
                let x_m = env
                    .world(index)
                    .map_or(f32::INFINITY, |world| world.state().base_position_m[0]);
                if dones[index] || x_m >= ends_m[index] {
                    active[index] = false;
                }
            }
            if !active.iter().any(|a| *a) {
                break;
            }
        }
        tallies.push(tally);
        progress(segment + 1, options.course.len());
    }
    let mut terrains: Vec<TerrainDiagnostics> = options
        .course
        .iter()
        .zip(&tallies)
        .map(|(kind, tally)| tally.finish(kind.name().to_owned()))
        .collect();
    let mut all = Tally::default();
    for tally in &tallies {
        all.merge(tally);
    }
    terrains.push(all.finish("all".to_owned()));

    // t-SNE over evenly subsampled trace steps.
    let stride = trace.len().div_ceil(options.tsne_points.max(1)).max(1);
    let chosen: Vec<usize> = (0..trace.len()).step_by(stride).collect();
    let tsne_options = TsneOptions {
        perplexity: options.tsne_perplexity,
        seed: options.seed,
        ..TsneOptions::default()
    };
    let embed = |pick: fn(&TraceStep) -> &[f32; LATENT_DIM]| {
        let data: Vec<f32> = chosen.iter().flat_map(|&i| *pick(&trace[i])).collect();
        tsne::embed(&data, LATENT_DIM, &tsne_options)
    };
    let latent_embedding = embed(|step| &step.latent)?;
    let estimate_embedding = embed(|step| &step.latent_estimate)?;
    Ok(DiagnoseReport {
        course: options.course.iter().map(|k| k.name().to_owned()).collect(),
        difficulty: options.difficulty,
        robots: n,
        segment_s: options.segment_s,
        speed_m_s: options.speed_m_s,
        seed: options.seed,
        terrains,
        tsne_kl_divergence: [
            latent_embedding.kl_divergence,
            estimate_embedding.kl_divergence,
        ],
        tsne_latent: chosen
            .iter()
            .copied()
            .zip(latent_embedding.points)
            .collect(),
        tsne_estimate: chosen
            .iter()
            .copied()
            .zip(estimate_embedding.points)
            .collect(),
        trace,
    })
}

/// `(name, points)` pairs for a panel: one series per terrain.
fn named<'a>(names: &[&'a str], values: &'a [Vec<(f64, f64)>]) -> Vec<(&'a str, &'a [(f64, f64)])> {
    names
        .iter()
        .zip(values)
        .map(|(name, points)| (*name, points.as_slice()))
        .collect()
}

fn summary_cell(summary: &Summary) -> String {
    format!(
        "{:.4} ± {:.4} [{:.4}, {:.4}]",
        summary.mean, summary.std, summary.min, summary.max
    )
}

impl DiagnoseReport {
    /// The figures as Markdown: per terrain the norm ratio and cosine (mean ± std [min,
    /// max]) and the collision-state accuracy per body part.
    pub fn to_markdown(&self) -> String {
        let mut out = format!(
            "Estimator diagnostics (paper Fig. 6): {} robots per terrain, difficulty {:.2}, \
             forward at {:.2} m/s, up to {:.1} s per terrain, seed {}.\n\n",
            self.robots, self.difficulty, self.speed_m_s, self.segment_s, self.seed
        );
        out.push_str("| terrain | samples | ‖ẑ‖/‖z_l‖ mean ± std [min, max] | cos(ẑ, z_l) mean ± std [min, max] |\n");
        out.push_str("|---|---|---|---|\n");
        for terrain in &self.terrains {
            out.push_str(&format!(
                "| {} | {} | {} | {} |\n",
                terrain.terrain,
                terrain.samples,
                summary_cell(&terrain.norm_ratio),
                summary_cell(&terrain.cosine)
            ));
        }
        out.push_str("\nCollision-state accuracy (sigmoid(ĉ) > 0.5 vs c), with the share of steps in collision:\n\n| terrain |");
        for name in COLLISION_NAMES {
            out.push_str(&format!(" {name} |"));
        }
        out.push_str("\n|---|");
        out.push_str(&"---|".repeat(COLLISION_DIM));
        out.push('\n');
        for terrain in &self.terrains {
            out.push_str(&format!("| {} |", terrain.terrain));
            for ((_, accuracy), (_, rate)) in terrain
                .collision_accuracy
                .iter()
                .zip(&terrain.collision_rate)
            {
                out.push_str(&format!(
                    " {:.1} % ({:.1} %) |",
                    100.0 * accuracy,
                    100.0 * rate
                ));
            }
            out.push('\n');
        }
        out.push_str(
            "\nMean collision estimate sigmoid(ĉ) in collision / without (paper Fig. 6B: \
             higher in collision; – where there is none):\n\n| terrain |",
        );
        for name in COLLISION_NAMES {
            out.push_str(&format!(" {name} |"));
        }
        out.push_str("\n|---|");
        out.push_str(&"---|".repeat(COLLISION_DIM));
        out.push('\n');
        let cell = |value: f64| {
            if value.is_nan() {
                "–".to_owned()
            } else {
                format!("{value:.3}")
            }
        };
        for terrain in &self.terrains {
            out.push_str(&format!("| {} |", terrain.terrain));
            for ((_, in_contact), (_, free)) in terrain
                .collision_estimate_in_contact
                .iter()
                .zip(&terrain.collision_estimate_free)
            {
                out.push_str(&format!(" {} / {} |", cell(*in_contact), cell(*free)));
            }
            out.push('\n');
        }
        out.push_str(&format!(
            "\nt-SNE KL divergence: z_l {:.3}, ẑ {:.3}.\n",
            self.tsne_kl_divergence[0], self.tsne_kl_divergence[1]
        ));
        out
    }

    /// Points of trace steps, `(trace index, point)`, as one series per terrain (to colour
    /// by terrain).
    fn by_terrain(
        &self,
        points: impl IntoIterator<Item = (usize, (f64, f64))>,
    ) -> Vec<Vec<(f64, f64)>> {
        let mut series = vec![Vec::new(); self.course.len()];
        for (index, point) in points {
            series[self.trace[index].terrain].push(point);
        }
        series
    }

    /// Writes `collision_states.png` (Fig. 6B), `latent_agreement.png` (Fig. 6D) and
    /// `latent_tsne.png` (Fig. 6C and 7F) into `dir`; returns their paths.
    ///
    /// # Errors
    /// When a file cannot be written.
    pub fn write_plots(
        &self,
        dir: &Path,
        font: Option<&FontVec>,
    ) -> Result<Vec<PathBuf>, PngWriteError> {
        let names: Vec<&str> = self.course.iter().map(String::as_str).collect();
        let mut written = Vec::new();

        let (width, panel_height) = (1400usize, 260usize);
        let mut canvas = Canvas::new(width, panel_height * COLLISION_DIM, font);
        for (part, name) in COLLISION_NAMES.iter().enumerate() {
            let truth: Vec<(f64, f64)> = self
                .trace
                .iter()
                .map(|s| (s.time_s, f64::from(s.collision[part])))
                .collect();
            let estimate: Vec<(f64, f64)> = self
                .trace
                .iter()
                .map(|s| (s.time_s, f64::from(s.collision_estimate[part])))
                .collect();
            let rect = (
                0.0,
                (part * panel_height) as f64,
                width as f64,
                panel_height as f64,
            );
            lines_panel(
                &mut canvas,
                rect,
                &format!(
                    "{name}: true collision c and estimate sigmoid(ĉ) ({})",
                    names.join(" → ")
                ),
                "time (s)",
                &[("true c", &truth), ("estimate", &estimate)],
                Some((-0.05, 1.05)),
            );
        }
        written.push(dir.join("collision_states.png"));
        canvas.write_png(&written[written.len() - 1])?;

        let trace = || self.trace.iter().enumerate();
        let mut canvas = Canvas::new(width, 2 * 340, font);
        for (row, (title, values)) in [
            (
                "norm ratio ‖ẑ‖ / ‖z_l‖",
                self.by_terrain(trace().map(|(i, s)| (i, (s.time_s, s.norm_ratio)))),
            ),
            (
                "cosine similarity cos(ẑ, z_l)",
                self.by_terrain(trace().map(|(i, s)| (i, (s.time_s, s.cosine)))),
            ),
        ]
        .into_iter()
        .enumerate()
        {
            let series = named(&names, &values);
            let rect = (0.0, (row * 340) as f64, width as f64, 340.0);
            lines_panel(&mut canvas, rect, title, "time (s)", &series, None);
        }
        written.push(dir.join("latent_agreement.png"));
        canvas.write_png(&written[written.len() - 1])?;

        let mut canvas = Canvas::new(width, 2 * 340 + 560, font);
        for axis in 0..2 {
            let values = self.by_terrain(
                self.tsne_latent
                    .iter()
                    .map(|&(i, point)| (i, (self.trace[i].time_s, point[axis]))),
            );
            let series = named(&names, &values);
            let rect = (0.0, (axis * 340) as f64, width as f64, 340.0);
            lines_panel(
                &mut canvas,
                rect,
                &format!("t-SNE dimension {} of z_l over time", axis + 1),
                "time (s)",
                &series,
                None,
            );
        }
        for (column, (title, embedding)) in [
            ("t-SNE of z_l (privileged latent)", &self.tsne_latent),
            ("t-SNE of ẑ (estimated latent)", &self.tsne_estimate),
        ]
        .into_iter()
        .enumerate()
        {
            let values = self.by_terrain(
                embedding
                    .iter()
                    .map(|&(i, point)| (i, (point[0], point[1]))),
            );
            let series = named(&names, &values);
            let half = width as f64 / 2.0;
            let rect = (column as f64 * half, 680.0, half, 560.0);
            scatter_panel(&mut canvas, rect, title, &series);
        }
        written.push(dir.join("latent_tsne.png"));
        canvas.write_png(&written[written.len() - 1])?;
        Ok(written)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::NetworkConfig;

    #[test]
    fn ratio_and_cosine_of_known_vectors() {
        let (ratio, cosine) = norm_ratio_and_cosine(&[2.0, 0.0], &[1.0, 0.0]);
        assert!((ratio - 2.0).abs() < 1e-12 && (cosine - 1.0).abs() < 1e-12);
        let (ratio, cosine) = norm_ratio_and_cosine(&[0.0, 3.0], &[4.0, 0.0]);
        assert!((ratio - 0.75).abs() < 1e-12 && cosine.abs() < 1e-12);
        let summary = Summary::of(&[1.0, 3.0]);
        assert_eq!(
            (summary.mean, summary.std, summary.min, summary.max),
            (2.0, 1.0, 1.0, 3.0)
        );
        assert!(Summary::of(&[]).mean.is_nan());
    }

    /// The in-collision and free means of sigmoid(ĉ) are kept apart per part, so a head
    /// that never says "contact" shows as such even where its accuracy is high.
    #[test]
    fn collision_estimates_are_averaged_apart_in_and_out_of_collision() {
        let mut tally = Tally::default();
        let mut other = Tally::default();
        // Part 0 (head) in collision on one step of four; part 1 never.
        tally.add(
            &[1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            &[0.3; COLLISION_DIM],
            1.0,
            1.0,
        );
        tally.add(&[0.0; COLLISION_DIM], &[0.1; COLLISION_DIM], 1.0, 1.0);
        other.add(&[0.0; COLLISION_DIM], &[0.2; COLLISION_DIM], 1.0, 1.0);
        other.add(&[0.0; COLLISION_DIM], &[0.0; COLLISION_DIM], 1.0, 1.0);
        tally.merge(&other);
        let report = tally.finish("all".to_owned());
        // Never above 0.5: right on 3 of 4 head steps, yet it detected nothing.
        assert_eq!(report.collision_accuracy[0].1, 0.75);
        assert!((report.collision_estimate_in_contact[0].1 - 0.3).abs() < 1e-6);
        assert!((report.collision_estimate_free[0].1 - 0.1).abs() < 1e-6);
        assert!(report.collision_estimate_in_contact[1].1.is_nan());
        assert!((report.collision_estimate_free[1].1 - 0.15).abs() < 1e-6);
    }

    fn small_networks() -> PplNetworks<f32> {
        let config = NetworkConfig {
            proprio_encoder_hidden: vec![16],
            proprio_decoder_hidden: vec![16],
            ground_encoder_hidden: vec![16],
            space_encoder_hidden: vec![16],
            feature_encoder_hidden: vec![16],
            actor_hidden: vec![16],
            critic_hidden: vec![16],
            ..NetworkConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        PplNetworks::new(&config, 0.5, &mut rng)
    }

    fn small_options() -> DiagnoseOptions {
        DiagnoseOptions {
            course: vec![TerrainKind::FlatTunnel, TerrainKind::StairsUp],
            robots: 2,
            segment_s: 0.4,
            tsne_points: 40,
            tsne_perplexity: 5.0,
            ..DiagnoseOptions::default()
        }
    }

    #[test]
    fn a_short_course_reports_every_terrain_and_is_reproducible() {
        let networks = small_networks();
        let config = RunConfig::default();
        let robot = RobotDescription::go2();
        let options = small_options();
        let mut calls = Vec::new();
        let report = run_diagnostics(&networks, None, &config, &robot, &options, |d, t| {
            calls.push((d, t))
        })
        .expect("runs");
        assert_eq!(calls, vec![(1, 2), (2, 2)]);
        assert_eq!(report.terrains.len(), 3);
        assert_eq!(report.terrains[2].terrain, "all");
        // 20 steps per terrain, two robots, none of which crosses a course in 0.4 s.
        assert_eq!(report.terrains[0].samples, 40);
        assert_eq!(report.terrains[2].samples, 80);
        assert_eq!(report.trace.len(), 40);
        assert!(report.trace.windows(2).all(|w| w[1].time_s > w[0].time_s));
        for step in &report.trace {
            assert!(step.norm_ratio.is_finite() && step.norm_ratio > 0.0);
            assert!((-1.0..=1.0).contains(&step.cosine));
        }
        assert_eq!(report.tsne_latent.len(), 40);
        // Untrained networks: the estimate is not the latent.
        assert!(report.terrains[2].cosine.mean < 0.99);
        let again =
            run_diagnostics(&networks, None, &config, &robot, &options, |_, _| {}).expect("runs");
        assert_eq!(again.to_markdown(), report.to_markdown());
        let markdown = report.to_markdown();
        assert!(markdown.contains("| flat_tunnel | 40 |"), "{markdown}");

        let dir = tempfile::tempdir().expect("temp dir");
        let paths = report.write_plots(dir.path(), None).expect("plots");
        assert_eq!(paths.len(), 3);
        for path in paths {
            let bytes = std::fs::read(&path).expect("written");
            assert!(bytes.starts_with(b"\x89PNG"), "{}", path.display());
        }
    }

    #[test]
    fn a_view_the_encoders_do_not_take_is_an_error() {
        let networks = small_networks();
        let mut config = RunConfig::default();
        config.sim.privileged_view = common::config::PrivilegedView::ElevationMap;
        let result = run_diagnostics(
            &networks,
            None,
            &config,
            &RobotDescription::go2(),
            &small_options(),
            |_, _| {},
        );
        assert!(
            matches!(result, Err(DiagnoseError::ViewMismatch { .. })),
            "{result:?}"
        );
        let empty = DiagnoseOptions {
            course: Vec::new(),
            ..small_options()
        };
        assert!(matches!(
            run_diagnostics(
                &networks,
                None,
                &config,
                &RobotDescription::go2(),
                &empty,
                |_, _| {}
            ),
            Err(DiagnoseError::Empty(_))
        ));
    }
}
