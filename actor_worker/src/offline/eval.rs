//! `actor_worker eval`: the paper's success-rate protocol (SPEC §8, issue 8 §2).
//!
//! For every terrain (flat tunnel, stairs tunnel), relative height (tunnel height / 0.20 m,
//! the Go2's crouch height) and direction (forward, backward, lateral), `robots` Go2s each
//! get a fresh tunnel of that height (entrance, length and stair width drawn per robot as in
//! Table III) and a command of `speed_m_s` through it, heading held; the policy acts
//! deterministically (the action mean), or with `sample_actions` as it acts in training
//! (μ + σ·ε, seeded per cell), which tells a policy that only moves with its exploration
//! noise from one that cannot cross. A robot succeeds when its base passes the tunnel
//! exit by half a body length ([`crate::terrain::EXIT_MARGIN_M`]) before its episode ends
//! (a termination or the `duration_s` time-out). This runs for `seeds` seeds; each cell of
//! the table is the success rate's mean ± std over the seeds. The failures are split into
//! terminated and timed out, with how far past the entrance the failed robots got: a policy
//! whose mean action stops at the entrance reads differently from one that falls inside.
//!
//! Directions are forward, backward, left (left side first) and right (right side first),
//! reported apart: a policy may learn one side and not the other. The stairs tunnel is
//! walked up and down (the paper reports both). Heights are limited to what the generators
//! build: flat tunnel 0.22–0.40 m (1.10–2.00), stairs tunnel 0.25–0.35 m (1.25–1.75), whose
//! step height follows the same curriculum parameter (0.1 m steps at 1.25, as in the paper).

use crate::env::{BatchedEnv, EnvError};
use crate::sim::RobotDescription;
use crate::terrain::{
    TerrainCourse, TerrainKind, Traversal, EXIT_MARGIN_M, FLAT_TUNNEL_CLEARANCE_RANGE_M,
    STAIRS_TUNNEL_CLEARANCE_RANGE_M,
};
use common::config::{RunConfig, SimConfig, TerrainPreset};
use common::layout::{NUM_JOINTS, POLICY_DT_S};
use common::nn::{PolicyNetworks, PolicyWorkspace};
use common::plot::{bar_panel, Bar, Canvas, FontVec, PngWriteError, BLACK};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The crouch height that relative heights refer to (m), the paper's 0.20 m.
pub const CROUCH_HEIGHT_M: f32 = 0.20;

/// Why an evaluation could not run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A relative height the terrain's generator cannot build.
    #[error(
        "{terrain}: relative height {relative:.2} ({height_m:.3} m) is outside {low:.2}–{high:.2}"
    )]
    HeightOutOfRange {
        /// The terrain.
        terrain: &'static str,
        /// The height asked for.
        relative: f32,
        /// In metres.
        height_m: f32,
        /// Lowest relative height built.
        low: f32,
        /// Highest.
        high: f32,
    },
    /// Nothing to evaluate (no robots, seeds, terrains, heights or directions).
    #[error("nothing to evaluate: {0}")]
    Empty(&'static str),
    /// The environments could not be built or stepped.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The policy returned a non-finite action.
    #[error("the policy returned a non-finite action")]
    NonFiniteAction,
}

/// An evaluation terrain.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EvalTerrain {
    /// A low ceiling over flat ground.
    FlatTunnel,
    /// A ceiling over stairs up, parallel to the stair slope plane.
    StairsTunnelUp,
    /// A ceiling over stairs down, parallel to the stair slope plane.
    StairsTunnelDown,
}

impl EvalTerrain {
    /// Name in tables and on the command line.
    pub const fn name(self) -> &'static str {
        match self {
            EvalTerrain::FlatTunnel => "flat_tunnel",
            EvalTerrain::StairsTunnelUp => "stairs_tunnel_up",
            EvalTerrain::StairsTunnelDown => "stairs_tunnel_down",
        }
    }

    /// Every terrain, in table order.
    pub const ALL: [EvalTerrain; 3] = [
        EvalTerrain::FlatTunnel,
        EvalTerrain::StairsTunnelUp,
        EvalTerrain::StairsTunnelDown,
    ];

    /// Parses a name; `stairs_tunnel` (the name before the down direction existed) is the
    /// stairs tunnel walked up.
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "stairs_tunnel" => Some(EvalTerrain::StairsTunnelUp),
            _ => Self::ALL.into_iter().find(|t| t.name() == name),
        }
    }

    fn kind(self) -> TerrainKind {
        match self {
            EvalTerrain::FlatTunnel => TerrainKind::FlatTunnel,
            EvalTerrain::StairsTunnelUp => TerrainKind::StairsTunnelUp,
            EvalTerrain::StairsTunnelDown => TerrainKind::StairsTunnelDown,
        }
    }

    /// Clearance at difficulty 0 and 1 (m).
    fn clearance_range_m(self) -> [f32; 2] {
        match self {
            EvalTerrain::FlatTunnel => FLAT_TUNNEL_CLEARANCE_RANGE_M,
            EvalTerrain::StairsTunnelUp | EvalTerrain::StairsTunnelDown => {
                STAIRS_TUNNEL_CLEARANCE_RANGE_M
            }
        }
    }

    /// The paper's heights (relative): flat 1.10 … 2.00, stairs 1.25 … 1.75.
    pub fn default_relative_heights(self) -> Vec<f32> {
        match self {
            EvalTerrain::FlatTunnel => vec![1.10, 1.25, 1.50, 1.75, 2.00],
            EvalTerrain::StairsTunnelUp | EvalTerrain::StairsTunnelDown => {
                vec![1.25, 1.50, 1.75]
            }
        }
    }

    /// The generator's difficulty for a tunnel `height_m` high.
    pub(crate) fn difficulty(self, relative: f32) -> Result<f32, EvalError> {
        let [easy, hard] = self.clearance_range_m();
        let height_m = relative * CROUCH_HEIGHT_M;
        let difficulty = (easy - height_m) / (easy - hard);
        if !(-1e-4..=1.0 + 1e-4).contains(&difficulty) {
            return Err(EvalError::HeightOutOfRange {
                terrain: self.name(),
                relative,
                height_m,
                low: hard / CROUCH_HEIGHT_M,
                high: easy / CROUCH_HEIGHT_M,
            });
        }
        Ok(difficulty.clamp(0.0, 1.0))
    }
}

/// A direction of travel through the tunnel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EvalDirection {
    /// Head first.
    Forward,
    /// Tail first.
    Backward,
    /// Sideways, left side first (walking to the robot's left).
    Left,
    /// Sideways, right side first.
    Right,
}

impl EvalDirection {
    /// Every direction, in table order.
    pub const ALL: [EvalDirection; 4] = [
        EvalDirection::Forward,
        EvalDirection::Backward,
        EvalDirection::Left,
        EvalDirection::Right,
    ];

    /// Name in tables and on the command line.
    pub const fn name(self) -> &'static str {
        match self {
            EvalDirection::Forward => "forward",
            EvalDirection::Backward => "backward",
            EvalDirection::Left => "left",
            EvalDirection::Right => "right",
        }
    }

    /// Parses a name.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|d| d.name() == name)
    }

    /// Parses a name or `lateral` (both sideways directions).
    pub fn parse_many(name: &str) -> Option<Vec<Self>> {
        match name {
            "lateral" => Some(vec![EvalDirection::Left, EvalDirection::Right]),
            _ => Self::parse(name).map(|d| vec![d]),
        }
    }

    /// The course traversal of this direction.
    pub fn traversal(self) -> Traversal {
        match self {
            EvalDirection::Forward => Traversal::Forward,
            EvalDirection::Backward => Traversal::Backward,
            EvalDirection::Left => Traversal::LeftSideFirst,
            EvalDirection::Right => Traversal::RightSideFirst,
        }
    }
}

/// What to evaluate.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalOptions {
    /// Robots per cell and seed (paper: 2000).
    pub robots: usize,
    /// Seeds (paper: 10); seed k is `first_seed + k`.
    pub seeds: usize,
    /// The first seed.
    pub first_seed: u64,
    /// Episode length (s) (paper: 20).
    pub duration_s: f32,
    /// Commanded speed through the tunnel (m/s).
    pub speed_m_s: f32,
    /// Terrains, each with its relative heights.
    pub terrains: Vec<(EvalTerrain, Vec<f32>)>,
    /// Directions.
    pub directions: Vec<EvalDirection>,
    /// Act with the policy's Gaussian (μ + σ·ε, as the rollout workers do) instead of its
    /// mean (the paper's protocol, `false`).
    pub sample_actions: bool,
}

impl Default for EvalOptions {
    /// The paper's protocol: 2000 robots, 10 seeds, 20 s, the flat tunnel and the stairs
    /// tunnel up and down at their default heights, all four directions, 0.5 m/s.
    fn default() -> Self {
        Self {
            robots: 2000,
            seeds: 10,
            first_seed: 1,
            duration_s: 20.0,
            speed_m_s: 0.5,
            terrains: EvalTerrain::ALL
                .into_iter()
                .map(|t| (t, t.default_relative_heights()))
                .collect(),
            directions: EvalDirection::ALL.to_vec(),
            sample_actions: false,
        }
    }
}

/// One cell of the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalCell {
    /// The terrain.
    pub terrain: EvalTerrain,
    /// Tunnel height / 0.20 m.
    pub relative_height: f32,
    /// Tunnel height (m).
    pub height_m: f32,
    /// The direction.
    pub direction: EvalDirection,
    /// Success rate per seed.
    pub success_per_seed: Vec<f64>,
    /// Mean over seeds.
    pub success_mean: f64,
    /// Standard deviation over seeds (population).
    pub success_std: f64,
    /// Share of the robots whose episode was terminated (tilt, base too low, trunk on the
    /// ground where the run ends episodes on it, a diverged state) before the exit, mean over
    /// seeds; the other failures ran out of time. Absent (0) in reports written before it
    /// was kept.
    #[serde(default)]
    pub terminated_mean: f64,
    /// How far past the tunnel entrance (m, along the course; negative: before it) the failed
    /// robots' bases (the trunk's centre: at 0 half the body is inside) got at their furthest, mean over the failed robots of all seeds; `None`
    /// when none failed (or in older reports). Tells a robot that stops at the entrance from
    /// one that stalls inside.
    #[serde(default)]
    pub failed_reach_m: Option<f64>,
}

/// How the robots of one cell and seed ended.
#[derive(Debug, Clone, Copy)]
pub(crate) struct CellOutcome {
    /// Robots whose base passed the exit margin / robots.
    pub(crate) success_rate: f64,
    /// Robots terminated before the exit / robots.
    pub(crate) terminated_rate: f64,
    /// Σ over the failed robots of their furthest base x past the tunnel entrance (m).
    pub(crate) failed_reach_sum_m: f64,
    /// Robots that failed.
    pub(crate) failed: usize,
}

/// The whole evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Robots per cell and seed.
    pub robots: usize,
    /// Seeds.
    pub seeds: Vec<u64>,
    /// Episode length (s).
    pub duration_s: f32,
    /// Commanded speed (m/s).
    pub speed_m_s: f32,
    /// Whether the actions were sampled (μ + σ·ε) rather than the mean.
    pub sample_actions: bool,
    /// The cells, terrain by terrain, height by height, direction by direction.
    pub cells: Vec<EvalCell>,
}

/// One cell and seed to run.
#[derive(Debug, Clone, Copy)]
pub(crate) struct CellRun {
    pub(crate) terrain: EvalTerrain,
    pub(crate) difficulty: f32,
    pub(crate) direction: EvalDirection,
    pub(crate) seed: u64,
}

/// The simulation settings of pinned-course runs (evaluation, recording, diagnostics): the
/// run's, in crawl mode (which turns on the traversal and heading logic; pinned courses
/// replace its mix), without domain randomization, episodes `duration_s` long.
pub(crate) fn pinned_sim_config(config: &RunConfig, duration_s: f32) -> SimConfig {
    let mut sim = config.sim.clone();
    sim.terrain = TerrainPreset::CrawlMix;
    sim.domain_randomization = false;
    sim.episode_length_s = duration_s;
    sim
}

/// `n` robots, each on its own course of `cell` (entrance, length and stair width drawn per
/// robot from the cell's seed), pinned with the cell's traversal and `options.speed_m_s`,
/// without domain randomization, episodes `options.duration_s` long; and the x (m) each
/// robot's base must pass to succeed: the tunnel exit plus [`EXIT_MARGIN_M`].
pub(crate) fn pinned_tunnel_env(
    config: &RunConfig,
    robot: &RobotDescription,
    cell: &CellRun,
    n: usize,
    options: &EvalOptions,
) -> Result<(BatchedEnv, Vec<f32>), EvalError> {
    let sim = pinned_sim_config(config, options.duration_s);
    let mut env = BatchedEnv::new(n, &sim, &config.reward, robot, cell.seed)?;
    let mut exits_m = Vec::with_capacity(n);
    for index in 0..n {
        let mut rng = ChaCha8Rng::seed_from_u64(cell.seed);
        rng.set_stream(1_000_000 + index as u64);
        let course =
            TerrainCourse::generate_at_difficulty(cell.terrain.kind(), cell.difficulty, &mut rng);
        let exit_m = course
            .tunnel
            .map_or(course.length_m, |tunnel| tunnel.end_m + EXIT_MARGIN_M);
        exits_m.push(exit_m);
        env.pin_course(index, course, cell.direction.traversal(), options.speed_m_s)?;
    }
    Ok((env, exits_m))
}

/// The policy's deterministic action (the mean) for every env of `env` into `actions`
/// (N × 12); returns the estimator's output (N × 29: v̂, ĉ logits, ẑ).
///
/// # Errors
/// [`EvalError::NonFiniteAction`] when an action is not finite.
pub(crate) fn act_deterministically<'w>(
    networks: &PolicyNetworks,
    env: &BatchedEnv,
    workspace: &'w mut PolicyWorkspace,
    actions: &mut [f32],
) -> Result<&'w [f32], EvalError> {
    let output = env.output();
    let forward = networks.forward(
        output.history,
        output.proprio,
        output.command,
        env.num_envs(),
        workspace,
    );
    if !forward.action_mean.iter().all(|a| a.is_finite()) {
        return Err(EvalError::NonFiniteAction);
    }
    actions.copy_from_slice(forward.action_mean);
    Ok(forward.estimate)
}

/// The rng stream of the sampled actions of [`EvalOptions::sample_actions`] (the courses
/// use streams from 1,000,000 on).
const ACTION_NOISE_STREAM: u64 = 7;

/// How the robots of one cell and seed ended.
fn run_cell(
    networks: &PolicyNetworks,
    config: &RunConfig,
    robot: &RobotDescription,
    options: &EvalOptions,
    cell: CellRun,
) -> Result<CellOutcome, EvalError> {
    let mut workspace = PolicyWorkspace::new(networks, options.robots);
    // Its own stream per cell and seed, apart from the courses' streams.
    let mut rng = ChaCha8Rng::seed_from_u64(cell.seed);
    rng.set_stream(ACTION_NOISE_STREAM);
    let mut means = vec![0.0f32; options.robots * NUM_JOINTS];
    let mut log_probs = vec![0.0f32; options.robots];
    run_cell_with(config, robot, options, cell, |env, actions| {
        act_deterministically(networks, env, &mut workspace, actions)?;
        if options.sample_actions {
            means.copy_from_slice(actions);
            networks.sample_actions(
                &means,
                env.output().command,
                &mut rng,
                actions,
                &mut log_probs,
            );
        }
        Ok(())
    })
}

/// How one robot of a cell ended.
#[derive(Debug, Clone, Copy, PartialEq)]
enum RobotEnd {
    /// Its base passed the exit margin.
    Crossed,
    /// Its episode was terminated first.
    Terminated,
    /// Its time ran out first.
    TimedOut,
}

/// How the robots of one cell and seed ended when `act` chooses every step's actions
/// (N × 12) and may touch the environments first (the tests' scripted robots).
fn run_cell_with(
    config: &RunConfig,
    robot: &RobotDescription,
    options: &EvalOptions,
    cell: CellRun,
    mut act: impl FnMut(&mut BatchedEnv, &mut [f32]) -> Result<(), EvalError>,
) -> Result<CellOutcome, EvalError> {
    let n = options.robots;
    let (mut env, exits_m) = pinned_tunnel_env(config, robot, &cell, n, options)?;
    let entrances_m: Vec<f32> = (0..n)
        .map(|index| {
            env.course(index)
                .and_then(|course| course.tunnel)
                .map_or(0.0, |tunnel| tunnel.start_m)
        })
        .collect();
    let steps = (options.duration_s / POLICY_DT_S).round() as usize;
    // `None` at the end: still running when the loop ran out, a failure like a time-out.
    let mut ends: Vec<Option<RobotEnd>> = vec![None; n];
    // Furthest base x of each robot so far (a reset moves the base back to the spawn point;
    // the step that ends an episode is not seen, at most a step's motion).
    let mut furthest_m: Vec<f32> = (0..n)
        .map(|index| {
            env.world(index)
                .map_or(0.0, |world| world.state().base_position_m[0])
        })
        .collect();
    let mut actions = vec![0.0f32; n * NUM_JOINTS];
    for _ in 0..steps {
        act(&mut env, &mut actions)?;
        let output = env.step(&actions)?;
        let dones = output.dones.to_vec();
        let timeouts = output.timeouts.to_vec();
        for (index, end) in ends.iter_mut().enumerate() {
            if end.is_some() {
                continue;
            }
            if dones[index] {
                // Ended before passing the exit: terminated, or its time limit (the loop's
                // last step).
                *end = Some(if timeouts[index] {
                    RobotEnd::TimedOut
                } else {
                    RobotEnd::Terminated
                });
                continue;
            }
            let x_m = env
                .world(index)
                .map_or(f32::NEG_INFINITY, |world| world.state().base_position_m[0]);
            furthest_m[index] = furthest_m[index].max(x_m);
            if x_m >= exits_m[index] {
                *end = Some(RobotEnd::Crossed);
            }
        }
        if ends.iter().all(Option::is_some) {
            break;
        }
    }
    let count = |kind: RobotEnd| ends.iter().filter(|end| **end == Some(kind)).count();
    let crossed = count(RobotEnd::Crossed);
    let failed: Vec<usize> = (0..n)
        .filter(|&index| ends[index] != Some(RobotEnd::Crossed))
        .collect();
    Ok(CellOutcome {
        success_rate: crossed as f64 / n as f64,
        terminated_rate: count(RobotEnd::Terminated) as f64 / n as f64,
        failed_reach_sum_m: failed
            .iter()
            .map(|&index| f64::from(furthest_m[index] - entrances_m[index]))
            .sum(),
        failed: failed.len(),
    })
}

/// Runs the protocol; `progress(done, total)` is called after each cell and seed.
///
/// # Errors
/// [`EvalError`] for heights the generators cannot build, empty options, or a failing
/// environment or policy.
pub fn run_eval(
    networks: &PolicyNetworks,
    config: &RunConfig,
    robot: &RobotDescription,
    options: &EvalOptions,
    mut progress: impl FnMut(usize, usize),
) -> Result<EvalReport, EvalError> {
    if options.robots == 0 {
        return Err(EvalError::Empty("no robots"));
    }
    if options.seeds == 0 {
        return Err(EvalError::Empty("no seeds"));
    }
    if options.directions.is_empty() {
        return Err(EvalError::Empty("no directions"));
    }
    let mut plan = Vec::new();
    for (terrain, heights) in &options.terrains {
        for &relative in heights {
            let difficulty = terrain.difficulty(relative)?;
            for &direction in &options.directions {
                plan.push((*terrain, relative, difficulty, direction));
            }
        }
    }
    if plan.is_empty() {
        return Err(EvalError::Empty("no terrains or heights"));
    }
    let seeds: Vec<u64> = (0..options.seeds as u64)
        .map(|k| options.first_seed + k)
        .collect();
    let total = plan.len() * seeds.len();
    let mut done = 0;
    let mut cells = Vec::with_capacity(plan.len());
    for (terrain, relative, difficulty, direction) in plan {
        let mut per_seed = Vec::with_capacity(seeds.len());
        let (mut terminated, mut reach_sum_m, mut failed) = (0.0, 0.0, 0);
        for &seed in &seeds {
            let cell = CellRun {
                terrain,
                difficulty,
                direction,
                seed,
            };
            let outcome = run_cell(networks, config, robot, options, cell)?;
            per_seed.push(outcome.success_rate);
            terminated += outcome.terminated_rate;
            reach_sum_m += outcome.failed_reach_sum_m;
            failed += outcome.failed;
            done += 1;
            progress(done, total);
        }
        let mean = per_seed.iter().sum::<f64>() / per_seed.len() as f64;
        let variance =
            per_seed.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / per_seed.len() as f64;
        cells.push(EvalCell {
            terrain,
            relative_height: relative,
            height_m: relative * CROUCH_HEIGHT_M,
            direction,
            success_per_seed: per_seed,
            success_mean: mean,
            success_std: variance.sqrt(),
            terminated_mean: terminated / seeds.len() as f64,
            failed_reach_m: (failed > 0).then(|| reach_sum_m / failed as f64),
        });
    }
    Ok(EvalReport {
        robots: options.robots,
        seeds,
        duration_s: options.duration_s,
        speed_m_s: options.speed_m_s,
        sample_actions: options.sample_actions,
        cells,
    })
}

impl EvalReport {
    /// The table as Markdown, like the paper's: one row per terrain and height, one column
    /// per direction, success rate mean ± std in percent; then the failures: the share of
    /// robots terminated and the failed robots' mean furthest reach past the entrance.
    pub fn to_markdown(&self) -> String {
        let directions = self.directions();
        let mut text = format!(
            "Success rate (%), mean ± std over {} seeds of {} robots, {} s, {} m/s, {}\n\n| terrain | relative height | height (m) |",
            self.seeds.len(),
            self.robots,
            self.duration_s,
            self.speed_m_s,
            if self.sample_actions {
                "actions sampled (μ + σ·ε)"
            } else {
                "deterministic actions (the mean)"
            }
        );
        for direction in &directions {
            text.push_str(&format!(" {} |", direction.name()));
        }
        text.push_str("\n|---|---:|---:|");
        text.push_str(&"---:|".repeat(directions.len()));
        text.push('\n');
        self.push_rows(&mut text, &directions, |c| {
            format!(
                "{:.1} ± {:.1}",
                100.0 * c.success_mean,
                100.0 * c.success_std
            )
        });
        text.push_str(
            "\nFailures: terminated (% of robots) · the failed robots' furthest base position past the tunnel entrance (m, mean; negative: before it)\n\n| terrain | relative height | height (m) |",
        );
        for direction in &directions {
            text.push_str(&format!(" {} |", direction.name()));
        }
        text.push_str("\n|---|---:|---:|");
        text.push_str(&"---:|".repeat(directions.len()));
        text.push('\n');
        self.push_rows(&mut text, &directions, |c| match c.failed_reach_m {
            Some(reach_m) => format!("{:.1} · {reach_m:+.2}", 100.0 * c.terminated_mean),
            None => "none failed".to_string(),
        });
        text
    }

    /// One Markdown row per terrain and height of the report, one column per direction, each
    /// cell written by `write`.
    fn push_rows(
        &self,
        text: &mut String,
        directions: &[EvalDirection],
        write: impl Fn(&EvalCell) -> String,
    ) {
        let mut rows: Vec<(EvalTerrain, f32)> = Vec::new();
        for cell in &self.cells {
            if !rows.contains(&(cell.terrain, cell.relative_height)) {
                rows.push((cell.terrain, cell.relative_height));
            }
        }
        for (terrain, relative) in rows {
            text.push_str(&format!(
                "| {} | {relative:.2} | {:.3} |",
                terrain.name(),
                relative * CROUCH_HEIGHT_M
            ));
            for direction in directions {
                let cell = self.cells.iter().find(|c| {
                    c.terrain == terrain
                        && c.relative_height == relative
                        && c.direction == *direction
                });
                match cell {
                    Some(c) => text.push_str(&format!(" {} |", write(c))),
                    None => text.push_str(" — |"),
                }
            }
            text.push('\n');
        }
    }

    /// The directions of the report in first-seen order.
    fn directions(&self) -> Vec<EvalDirection> {
        let mut directions: Vec<EvalDirection> = Vec::new();
        for cell in &self.cells {
            if !directions.contains(&cell.direction) {
                directions.push(cell.direction);
            }
        }
        directions
    }

    /// One PNG per terrain, `success_<terrain>.png` in `out_dir`: success rate (%) against
    /// relative height, a bar per direction with its ± std over seeds, as in the paper's
    /// figures. Text needs a font ([`common::plot::find_font`]); without one the bars are
    /// drawn alone. Returns the files written.
    ///
    /// # Errors
    /// [`PngWriteError`] when a file cannot be written.
    pub fn write_plots(
        &self,
        out_dir: &std::path::Path,
        font: Option<&FontVec>,
    ) -> Result<Vec<std::path::PathBuf>, PngWriteError> {
        let directions = self.directions();
        let names: Vec<&str> = directions.iter().map(|d| d.name()).collect();
        let mut terrains: Vec<EvalTerrain> = Vec::new();
        for cell in &self.cells {
            if !terrains.contains(&cell.terrain) {
                terrains.push(cell.terrain);
            }
        }
        let mut written = Vec::new();
        for terrain in terrains {
            let mut heights: Vec<f32> = Vec::new();
            for cell in self.cells.iter().filter(|c| c.terrain == terrain) {
                if !heights.contains(&cell.relative_height) {
                    heights.push(cell.relative_height);
                }
            }
            let groups: Vec<(String, Vec<Option<Bar>>)> = heights
                .iter()
                .map(|&relative| {
                    let bars = directions
                        .iter()
                        .map(|&direction| {
                            self.cells
                                .iter()
                                .find(|c| {
                                    c.terrain == terrain
                                        && c.relative_height == relative
                                        && c.direction == direction
                                })
                                .map(|c| Bar {
                                    value: 100.0 * c.success_mean,
                                    error: 100.0 * c.success_std,
                                })
                        })
                        .collect();
                    (format!("{relative:.2}"), bars)
                })
                .collect();
            let title = format!(
                "{}: success rate (%), mean ± std over {} seeds of {} robots",
                terrain.name(),
                self.seeds.len(),
                self.robots
            );
            let path = out_dir.join(format!("success_{}.png", terrain.name()));
            write_success_bar_plot(
                &path,
                &title,
                260 + 110 * groups.len(),
                &names,
                &groups,
                font,
            )?;
            written.push(path);
        }
        Ok(written)
    }
}

/// One success-rate bar plot (%, 0–100, against relative height) under `title`, at least
/// `min_width` pixels wide and as wide as its title: what `eval` and `compare` draw.
///
/// # Errors
/// [`PngWriteError`] when the file cannot be written.
pub(crate) fn write_success_bar_plot(
    path: &std::path::Path,
    title: &str,
    min_width: usize,
    series: &[&str],
    groups: &[(String, Vec<Option<Bar>>)],
    font: Option<&FontVec>,
) -> Result<(), PngWriteError> {
    let title_width = Canvas::new(1, 1, font).text_width(18.0, title) as usize + 32;
    let (width, height) = (min_width.max(640).max(title_width), 420);
    let mut canvas = Canvas::new(width, height, font);
    canvas.text(16.0, 8.0, 18.0, title, BLACK);
    bar_panel(
        &mut canvas,
        (0.0, 36.0, width as f64, (height - 36) as f64),
        "",
        "relative height (tunnel height / 0.20 m)",
        series,
        groups,
        (0.0, 100.0),
    );
    canvas.write_png(path)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use common::config::NetworkConfig;
    use common::nn::PplNetworks;

    /// A tiny random policy for tests of the evaluation and the recorder.
    pub(crate) fn small_policy() -> PolicyNetworks {
        let layout = NetworkConfig {
            proprio_encoder_hidden: vec![16],
            proprio_decoder_hidden: vec![8],
            ground_encoder_hidden: vec![8],
            space_encoder_hidden: vec![8],
            feature_encoder_hidden: vec![8],
            actor_hidden: vec![16],
            critic_hidden: vec![8],
            ..NetworkConfig::default()
        };
        PplNetworks::<f32>::new(&layout, 1.0, &mut ChaCha8Rng::seed_from_u64(3))
            .to_policy_networks(None)
    }

    #[test]
    fn heights_map_onto_the_generators_and_out_of_range_ones_are_refused() {
        let flat = EvalTerrain::FlatTunnel;
        assert!((flat.difficulty(1.10).expect("0.22 m") - 1.0).abs() < 1e-5);
        assert!(flat.difficulty(2.0).expect("0.40 m").abs() < 1e-5);
        let error = flat.difficulty(1.0).expect_err("0.20 m is below the range");
        assert!(error.to_string().contains("1.10–2.00"), "{error}");
        for stairs in [EvalTerrain::StairsTunnelUp, EvalTerrain::StairsTunnelDown] {
            assert!((stairs.difficulty(1.25).expect("0.25 m") - 1.0).abs() < 1e-5);
            assert!(stairs.difficulty(2.0).is_err());
            assert_eq!(EvalTerrain::parse(stairs.name()), Some(stairs));
        }
        assert_eq!(
            EvalDirection::parse_many("lateral"),
            Some(vec![EvalDirection::Left, EvalDirection::Right])
        );
        assert_eq!(EvalDirection::parse("lateral"), None);
        assert_eq!(
            EvalTerrain::parse("stairs_tunnel"),
            Some(EvalTerrain::StairsTunnelUp)
        );
        assert!(EvalTerrain::parse("moon").is_none());
        assert_eq!(EvalOptions::default().terrains.len(), 3);
        assert_eq!(EvalOptions::default().directions.len(), 4);
    }

    #[test]
    fn a_fixed_policy_and_seed_give_the_same_table_twice() {
        let config = RunConfig::default();
        let robot = RobotDescription::go2();
        let options = EvalOptions {
            robots: 3,
            seeds: 2,
            first_seed: 5,
            duration_s: 1.0,
            speed_m_s: 0.5,
            terrains: vec![(EvalTerrain::FlatTunnel, vec![1.5])],
            directions: vec![EvalDirection::Forward, EvalDirection::Left],
            sample_actions: false,
        };
        let policy = small_policy();
        let mut calls = 0;
        let first =
            run_eval(&policy, &config, &robot, &options, |_, _| calls += 1).expect("evaluates");
        let second = run_eval(&policy, &config, &robot, &options, |_, _| {}).expect("again");
        assert_eq!(first, second);
        assert_eq!(calls, 4);
        assert_eq!(first.cells.len(), 2);
        // 1 s at 0.5 m/s cannot reach an exit ≥ 2 m away: every robot fails.
        assert!(first.cells.iter().all(|c| c.success_mean == 0.0));
        let table = first.to_markdown();
        assert!(
            table.contains("| flat_tunnel | 1.50 | 0.300 | 0.0 ± 0.0 | 0.0 ± 0.0 |"),
            "{table}"
        );
        assert!(table.contains("deterministic actions"), "{table}");
        // Every robot failed, none by a termination, each somewhere short of the exit.
        assert!(first
            .cells
            .iter()
            .all(|c| c.terminated_mean == 0.0 && c.failed_reach_m.is_some()));
        assert!(
            table.contains("Failures: terminated (% of robots)"),
            "{table}"
        );
        assert!(table.contains("| 0.0 · "), "{table}");
        // Sampled actions are seeded per cell: the same table twice, and it says so.
        let sampled = EvalOptions {
            sample_actions: true,
            ..options.clone()
        };
        let first = run_eval(&policy, &config, &robot, &sampled, |_, _| {}).expect("sampled");
        let second = run_eval(&policy, &config, &robot, &sampled, |_, _| {}).expect("again");
        assert_eq!(first, second);
        assert!(first.to_markdown().contains("actions sampled"));
        let empty = EvalOptions {
            directions: Vec::new(),
            ..options
        };
        assert!(run_eval(&policy, &config, &robot, &empty, |_, _| {}).is_err());
    }

    #[test]
    fn robots_carried_past_the_exit_succeed_and_the_others_fail() {
        // A scripted course-clearer: even robots are carried 3 cm along the course (+x in
        // every traversal) each step, robot 1 stands, robot 3 is held with its base on the
        // ground. 3 s carry an even robot 4.5 m, past any exit; robot 1 never reaches the
        // entrance and runs out of time; robot 3 is terminated (its trunk on the ground:
        // the default config ends episodes on it).
        let config = RunConfig::default();
        let robot = RobotDescription::go2();
        for (terrain, direction) in [
            (EvalTerrain::FlatTunnel, EvalDirection::Forward),
            (EvalTerrain::StairsTunnelUp, EvalDirection::Left),
            (EvalTerrain::StairsTunnelDown, EvalDirection::Backward),
        ] {
            let options = EvalOptions {
                robots: 4,
                seeds: 1,
                duration_s: 3.0,
                terrains: vec![(terrain, vec![1.75])],
                directions: vec![direction],
                ..EvalOptions::default()
            };
            let cell = CellRun {
                terrain,
                difficulty: terrain
                    .difficulty(1.75)
                    .expect("a height the generator builds"),
                direction,
                seed: 3,
            };
            let carried = run_cell_with(&config, &robot, &options, cell, |env, actions| {
                actions.fill(0.0);
                for index in (0..env.num_envs()).filter(|index| *index != 1) {
                    let Some(ground) = env.course(index).map(|c| c.ground.clone()) else {
                        continue;
                    };
                    if let Some(world) = env.world_mut(index) {
                        let state = *world.state();
                        let [x, y, z] = state.base_position_m;
                        let target = if index == 3 {
                            // Lying on the ground where it stands.
                            [x, y, ground.height_m(x, y) + 0.02]
                        } else {
                            // Upright, 3 cm further, at the same height over the ground.
                            let climb = ground.height_m(x + 0.03, y) - ground.height_m(x, y);
                            [x + 0.03, y, z + climb]
                        };
                        world.reset(target, state.yaw_rad(), &state.joint_pos_rad);
                    }
                }
                Ok(())
            })
            .expect("evaluates");
            let context = format!("{terrain:?} {direction:?}: {carried:?}");
            assert_eq!(carried.success_rate, 0.5, "{context}");
            assert_eq!(carried.terminated_rate, 0.25, "{context}");
            assert_eq!(carried.failed, 2, "{context}");
            // Neither failed robot left the spawn point, which lies before the entrance.
            assert!(carried.failed_reach_sum_m < 0.0, "{context}");
        }
    }

    #[test]
    fn reports_written_before_the_failure_columns_still_read() {
        let json = r#"{"terrain": "stairs_tunnel_up", "relative_height": 1.25, "height_m": 0.25,
            "direction": "backward", "success_per_seed": [0.25], "success_mean": 0.25,
            "success_std": 0.0}"#;
        let cell: EvalCell = serde_json::from_str(json).expect("an older cell reads");
        assert_eq!(cell.terminated_mean, 0.0);
        assert_eq!(cell.failed_reach_m, None);
        assert_eq!(cell.direction, EvalDirection::Backward);
    }

    #[test]
    fn the_plots_are_one_valid_png_per_terrain() {
        let cell = |terrain, relative_height: f32, direction, success_mean| EvalCell {
            terrain,
            relative_height,
            height_m: relative_height * CROUCH_HEIGHT_M,
            direction,
            success_per_seed: vec![success_mean],
            success_mean,
            success_std: 0.05,
            terminated_mean: 0.0,
            failed_reach_m: None,
        };
        let report = EvalReport {
            robots: 10,
            seeds: vec![1, 2],
            duration_s: 20.0,
            speed_m_s: 0.5,
            sample_actions: false,
            cells: vec![
                cell(EvalTerrain::FlatTunnel, 1.1, EvalDirection::Forward, 0.4),
                cell(EvalTerrain::FlatTunnel, 1.1, EvalDirection::Left, 0.2),
                cell(EvalTerrain::FlatTunnel, 1.1, EvalDirection::Right, 0.3),
                cell(EvalTerrain::FlatTunnel, 2.0, EvalDirection::Forward, 0.9),
                cell(
                    EvalTerrain::StairsTunnelUp,
                    1.5,
                    EvalDirection::Backward,
                    0.0,
                ),
                cell(
                    EvalTerrain::StairsTunnelDown,
                    1.5,
                    EvalDirection::Backward,
                    0.1,
                ),
            ],
        };
        let dir = tempfile::tempdir().expect("temp dir");
        for font in [common::plot::find_font(), None] {
            let written = report
                .write_plots(dir.path(), font.as_ref())
                .expect("plots");
            let names: Vec<String> = written
                .iter()
                .map(|p| p.file_name().expect("name").to_string_lossy().into_owned())
                .collect();
            assert_eq!(
                names,
                [
                    "success_flat_tunnel.png",
                    "success_stairs_tunnel_up.png",
                    "success_stairs_tunnel_down.png"
                ]
            );
            for path in &written {
                let bytes = std::fs::read(path).expect("read");
                let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
                let reader = decoder.read_info().expect("a valid PNG");
                assert!(reader.info().width >= 640 && reader.info().height == 420);
            }
        }
        let error = report
            .write_plots(&dir.path().join("missing/folder"), None)
            .expect_err("no folder");
        assert!(error.to_string().contains("missing"), "{error}");
    }

    #[test]
    fn pinned_courses_survive_resets_with_their_traversal_and_speed() {
        let sim = common::config::SimConfig {
            terrain: TerrainPreset::CrawlMix,
            episode_length_s: 0.1,
            ..common::config::SimConfig::default()
        };
        let reward = common::config::RewardConfig::default();
        let mut env =
            BatchedEnv::new(2, &sim, &reward, &RobotDescription::go2(), 4).expect("batch");
        let course = TerrainCourse::generate_at_difficulty(
            TerrainKind::FlatTunnel,
            1.0,
            &mut ChaCha8Rng::seed_from_u64(2),
        );
        env.pin_course(1, course.clone(), Traversal::LeftSideFirst, 0.3)
            .expect("pins");
        let error = env
            .pin_course(2, course.clone(), Traversal::Forward, 0.3)
            .expect_err("no env 2");
        assert!(matches!(
            error,
            EnvError::EnvIndex {
                env: 2,
                num_envs: 2
            }
        ));
        let actions = vec![0.0; 2 * NUM_JOINTS];
        let mut resets = 0;
        for _ in 0..12 {
            let dones = env.step(&actions).expect("steps").dones.to_vec();
            resets += usize::from(dones[1]);
            assert_eq!(env.course(1), Some(&course));
            let command = env.commands().nth(1).expect("env 1");
            // Left side first: the course direction is base +y.
            assert_eq!(command.lin_vel_xy_m_s, [0.0, 0.3]);
        }
        assert!(resets >= 2, "episodes of 5 steps must end: {resets}");
    }

    #[test]
    fn tunnels_are_built_at_the_asked_height() {
        let course = TerrainCourse::generate_at_difficulty(
            TerrainKind::FlatTunnel,
            0.5,
            &mut ChaCha8Rng::seed_from_u64(1),
        );
        let tunnel = course.tunnel.expect("a tunnel");
        assert!(tunnel.end_m + EXIT_MARGIN_M > 1.5);
        // Halfway between 0.40 and 0.22 m.
        assert!(
            (tunnel.clearance_m - 0.31).abs() < 1e-5,
            "{}",
            tunnel.clearance_m
        );
        let difficulty = EvalTerrain::FlatTunnel.difficulty(1.55).expect("0.31 m");
        assert!((difficulty - 0.5).abs() < 1e-5);
    }
}
