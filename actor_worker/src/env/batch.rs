//! N independent Go2 worlds stepped together: actions in, observations, privileged state,
//! rewards and episode ends out, into buffers the environment owns (no allocation per step).
//!
//! One [`BatchedEnv::step`] per policy step (50 Hz), in this order for every environment:
//! 1. clip the action to ±[`ACTION_CLIP`], joint targets = default + 0.25 × action (eq. 2,
//!    [`common::proprioception::joint_targets`]), 4 physics substeps;
//! 2. rewards of the step (under the command the step was taken with), accumulated per
//!    episode per term;
//! 3. terminations (tilt, trunk–ground contact, base too low, non-finite physics) and
//!    time-outs (episode length), flagged apart: time-outs are bootstrapped, not failures;
//! 4. `next_proprio` = o_p after the step (the decoder's target o_{t+1}, before any reset);
//! 5. command resampling every `command_resample_s`;
//! 6. auto-reset of ended episodes (their statistics go to the [`EpisodeSummary`]);
//! 7. the observations the policy acts on next: history, o_p, command, privileged state.
//!
//! With `sim.terrain = "crawl_mix"` every environment runs courses of one Table II kind
//! ([`TerrainKind::for_env`]) at its own curriculum level: each reset builds a fresh course
//! (and world) at the level the last episode earned ([`super::curriculum`]), turns the robot
//! forward, backward or sideways to the course ([`Traversal`]) and points the linear command
//! along the course, with legged_gym's heading control holding the yaw (ω_z command =
//! 0.5 × yaw error, clipped to the ω_z range). The privileged scans (`sim.privileged_view`)
//! are taken with the observations when `sim.scans` or crawl_mix is on; domain randomization
//! (`sim.domain_randomization`) draws Table III at every reset and pushes the robot.

use super::command::{hold_heading, sample_command, Command, CommandSampler};
use super::curriculum::{curriculum_key, update_curriculum};
use super::episode::{finish_episode, CourseOutcome, EpisodeEnd, EpisodeSummary, FinishedEpisode};
use super::observe::{write_privileged, write_proprioception, BaseFrameMotion};
use super::randomize::{delay_observation, PushSchedule, RobotRandomization};
use super::reset::{reset_slot, write_first_observation, write_scans};
use super::reward::{RewardInputs, RewardTracker, NUM_REWARD_TERMS};
use super::scan::ScanPattern;
use super::slot::{ground_height_m, EnvSlot, EpisodeAccumulator, PinnedCourse, Shared};
use super::termination::{all_finite, episode_end};
use super::EnvError;
use crate::sim::{Go2World, RobotDescription};
use crate::terrain::{LevelScale, TerrainCourse, TerrainKind, Traversal};
use common::config::{PrivilegedView, RewardConfig, SimConfig, TerrainPreset};
use common::layout::{
    COMMAND_DIM, HISTORY_DIM, NUM_JOINTS, POLICY_DT_S, PRIVILEGED_DIM, PROPRIO_DIM,
};
use common::proprioception::{joint_targets, ProprioHistory, ACTION_CLIP};
use common::wire::CurriculumLevels;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// Everything one step writes, as row-major slices over the N environments.
#[derive(Debug, Clone, Copy)]
pub struct StepOutput<'a> {
    /// o_H, N × 210 (5 frames of scaled o_p, oldest first), for the next action.
    pub history: &'a [f32],
    /// o_p, N × 42 (scaled, [`common::layout::PROPRIO_SEGMENTS`]), for the next action; equal
    /// to the newest history frame.
    pub proprio: &'a [f32],
    /// Command, N × 3 (scaled, [`common::layout::COMMAND_SEGMENTS`]), for the next action.
    pub command: &'a [f32],
    /// Measured privileged state, N × 28 (scaled, [`common::layout::PRIVILEGED_SEGMENTS`]),
    /// at the same instant as `proprio`: the critic input and the estimator's targets v, c.
    pub privileged: &'a [f32],
    /// o_p right after this step and before any reset, N × 42: the decoder target o_{t+1} of
    /// the transition just taken (differs from `proprio` where the env was reset).
    pub next_proprio: &'a [f32],
    /// Ground half of the privileged view at the instant of `privileged`, N × ground dim
    /// ([`BatchedEnv::scan_dims`]: 720 polar ranges in m, [`super::scan`] order, for the
    /// default view); empty when scans are off.
    pub ground_scan: &'a [f32],
    /// Space half of the privileged view, N × space dim (720 for the polar view, 0 for the
    /// elevation map, 512 for the depth images); empty when scans are off.
    pub space_scan: &'a [f32],
    /// Step reward Σ weight × term × dt, N.
    pub rewards: &'a [f32],
    /// The episode ended at this step (terminated or timed out) and the env was reset, N.
    pub dones: &'a [bool],
    /// The episode ended by reaching its time limit (a subset of `dones`): bootstrap, N.
    pub timeouts: &'a [bool],
}

/// The per-step outputs, owned by the batch and reused every step.
#[derive(Debug, Clone)]
struct StepBuffers {
    history: Vec<[f32; HISTORY_DIM]>,
    proprio: Vec<[f32; PROPRIO_DIM]>,
    command: Vec<[f32; COMMAND_DIM]>,
    privileged: Vec<[f32; PRIVILEGED_DIM]>,
    next_proprio: Vec<[f32; PROPRIO_DIM]>,
    /// N × max(ground dim, 1): a row per env even when scans are off (rows of 1 unused value).
    ground_scan: Vec<f32>,
    space_scan: Vec<f32>,
    ground_dim: usize,
    space_dim: usize,
    rewards: Vec<f32>,
    dones: Vec<bool>,
    timeouts: Vec<bool>,
}

impl StepBuffers {
    fn new(num_envs: usize, (ground_dim, space_dim): (usize, usize)) -> Self {
        Self {
            history: vec![[0.0; HISTORY_DIM]; num_envs],
            proprio: vec![[0.0; PROPRIO_DIM]; num_envs],
            command: vec![[0.0; COMMAND_DIM]; num_envs],
            privileged: vec![[0.0; PRIVILEGED_DIM]; num_envs],
            next_proprio: vec![[0.0; PROPRIO_DIM]; num_envs],
            ground_scan: vec![0.0; num_envs * ground_dim.max(1)],
            space_scan: vec![0.0; num_envs * space_dim.max(1)],
            ground_dim,
            space_dim,
            rewards: vec![0.0; num_envs],
            dones: vec![false; num_envs],
            timeouts: vec![false; num_envs],
        }
    }

    fn view(&self) -> StepOutput<'_> {
        StepOutput {
            history: self.history.as_flattened(),
            proprio: self.proprio.as_flattened(),
            command: self.command.as_flattened(),
            privileged: self.privileged.as_flattened(),
            next_proprio: self.next_proprio.as_flattened(),
            ground_scan: &self.ground_scan[..self.rewards.len() * self.ground_dim],
            space_scan: &self.space_scan[..self.rewards.len() * self.space_dim],
            rewards: &self.rewards,
            dones: &self.dones,
            timeouts: &self.timeouts,
        }
    }
}

/// One environment's observation for the next action.
pub(super) struct ObservationOut<'a> {
    pub(super) history: &'a mut [f32; HISTORY_DIM],
    pub(super) proprio: &'a mut [f32; PROPRIO_DIM],
    pub(super) command: &'a mut [f32; COMMAND_DIM],
    pub(super) privileged: &'a mut [f32; PRIVILEGED_DIM],
    pub(super) ground_scan: &'a mut [f32],
    pub(super) space_scan: &'a mut [f32],
}

/// One environment's outputs for one step.
struct RowOut<'a> {
    observation: ObservationOut<'a>,
    next_proprio: &'a mut [f32; PROPRIO_DIM],
    reward: &'a mut f32,
    done: &'a mut bool,
    timeout: &'a mut bool,
}

impl StepBuffers {
    fn row(&mut self, env: usize) -> RowOut<'_> {
        let ground_stride = self.ground_dim.max(1);
        let space_stride = self.space_dim.max(1);
        RowOut {
            observation: ObservationOut {
                history: &mut self.history[env],
                proprio: &mut self.proprio[env],
                command: &mut self.command[env],
                privileged: &mut self.privileged[env],
                ground_scan: &mut self.ground_scan[env * ground_stride..][..self.ground_dim],
                space_scan: &mut self.space_scan[env * space_stride..][..self.space_dim],
            },
            next_proprio: &mut self.next_proprio[env],
            reward: &mut self.rewards[env],
            done: &mut self.dones[env],
            timeout: &mut self.timeouts[env],
        }
    }
}

/// N independent environments (SPEC §2, issue 3): one [`Go2World`] each, seeded ChaCha streams
/// per env, auto-reset, commands, observations and rewards.
pub struct BatchedEnv {
    shared: Shared,
    slots: Vec<EnvSlot>,
    buffers: StepBuffers,
    pool: Option<rayon::ThreadPool>,
    summary: EpisodeSummary,
    /// Every finished episode since the last take, when asked for (off in training).
    finished_log: Option<Vec<FinishedEpisode>>,
}

impl BatchedEnv {
    /// Builds `num_envs` worlds and resets them all; env i draws from the ChaCha8 stream i of
    /// `seed`, so a batch is reproducible and its envs are independent.
    ///
    /// # Errors
    /// [`EnvError::NoEnvironments`] for `num_envs == 0`, [`EnvError::Config`] for an invalid
    /// configuration, [`EnvError::Sim`] when a world cannot be built.
    pub fn new(
        num_envs: usize,
        sim_config: &SimConfig,
        reward_config: &RewardConfig,
        robot: &RobotDescription,
        seed: u64,
    ) -> Result<Self, EnvError> {
        if num_envs == 0 {
            return Err(EnvError::NoEnvironments);
        }
        sim_config.validate()?;
        reward_config.validate()?;
        let crawl = sim_config.terrain == TerrainPreset::CrawlMix;
        let scans = sim_config.takes_scans();
        let steps = |seconds: f32| ((seconds / POLICY_DT_S).round() as u32).max(1);
        let shared = Shared {
            sim: sim_config.clone(),
            crawl,
            view: scans.then_some(sim_config.privileged_view),
            pattern: ScanPattern::new(),
            domain_randomization: sim_config.domain_randomization,
            reward: reward_config.clone(),
            regularization_scale: common::curriculum::regularization_scale(reward_config, 0),
            sampler: CommandSampler::new(sim_config),
            robot: robot.clone(),
            default_joint_pos_rad: robot.default_joint_pos_rad(),
            joint_ranges_rad: robot.joint_ranges_rad(),
            reset_joint_noise_rad: sim_config.reset_joint_pos_noise_rad,
            max_episode_steps: steps(sim_config.episode_length_s),
            command_resample_steps: steps(sim_config.command_resample_s),
            terminate_tilt_rad: sim_config.terminate_tilt_rad,
            terminate_on_trunk_contact: sim_config.terminate_on_trunk_contact,
            terminate_base_height_m: sim_config.terminate_base_height_m,
        };
        let mut slots = Vec::with_capacity(num_envs);
        let fixed_traversals = Traversal::fixed_for_envs(num_envs, sim_config.traversal_shares);
        for (env, &fixed_traversal) in fixed_traversals.iter().enumerate() {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(env as u64);
            let (kind, level) = if crawl {
                let level = rng.random_range(0..=sim_config.curriculum_initial_max_level);
                (TerrainKind::for_env(env, num_envs), level)
            } else {
                (TerrainKind::Flat, 0)
            };
            let course =
                TerrainCourse::generate(kind, level, LevelScale::from_config(sim_config), &mut rng);
            slots.push(EnvSlot {
                world: Go2World::new(robot, sim_config, &course.colliders)?,
                course,
                kind,
                level,
                // Kinds are assigned in contiguous blocks and the traversals interleaved,
                // so every kind's environments get `sim.traversal_shares`.
                fixed_traversal: (crawl && sim_config.curriculum_per_traversal)
                    .then_some(fixed_traversal),
                traversal: None,
                course_speed_m_s: 0.0,
                pinned: None,
                randomization: RobotRandomization::nominal(robot, sim_config),
                push: PushSchedule::new(sim_config),
                previous_proprio: [0.0; PROPRIO_DIM],
                rng,
                command: Command::default(),
                tracker: RewardTracker::default(),
                history: ProprioHistory::default(),
                episode: EpisodeAccumulator::default(),
                episode_limit_steps: shared.max_episode_steps,
                curriculum_paused_steps: 0,
                finished: None,
            });
        }
        let pool = if sim_config.threads > 1 {
            Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(sim_config.threads)
                    .build()
                    .map_err(|e| EnvError::ThreadPool(e.to_string()))?,
            )
        } else {
            None
        };
        let dims = shared_view_dims(&shared);
        let mut batch = Self {
            shared,
            slots,
            buffers: StepBuffers::new(num_envs, dims),
            pool,
            summary: EpisodeSummary::default(),
            finished_log: None,
        };
        batch.reset();
        Ok(batch)
    }

    /// Number of environments N.
    pub fn num_envs(&self) -> usize {
        self.slots.len()
    }

    /// Values per environment of [`StepOutput::ground_scan`] and [`StepOutput::space_scan`]:
    /// (720, 720) for the polar view, (2160, 2160) Cartesian, (187, 0) elevation map, (512,
    /// 512) depth images, (0, 0) with scans off.
    pub fn scan_dims(&self) -> (usize, usize) {
        shared_view_dims(&self.shared)
    }

    /// The terrain kind and curriculum level of every environment.
    pub fn terrain_levels(&self) -> impl ExactSizeIterator<Item = (TerrainKind, usize)> + '_ {
        self.slots.iter().map(|slot| (slot.kind, slot.level))
    }

    /// The curriculum over these environments: per terrain kind, environments at each level
    /// (empty on flat ground); with `sim.curriculum_per_traversal`, per
    /// `"<kind>/<traversal>"` ([`curriculum_key`]). Pinned environments (evaluation) are not
    /// counted.
    pub fn curriculum_levels(&self) -> CurriculumLevels {
        let mut levels = CurriculumLevels::default();
        if self.shared.crawl {
            for slot in self.slots.iter().filter(|slot| slot.pinned.is_none()) {
                levels.add(&curriculum_key(slot.kind, slot.fixed_traversal), slot.level);
            }
        }
        levels
    }

    /// Moves every environment to a level drawn from `levels` for its terrain kind (kinds
    /// absent there keep theirs) and starts a fresh episode on a course of that level: a
    /// worker joining a run (a resumed one, or after a crash) starts where the run's
    /// curriculum is, not at level 0. Meant for a batch that has not stepped yet: running
    /// episodes are dropped uncounted. Returns the environments moved.
    ///
    /// Episodes that end within one episode length from here move no level. `levels` is a
    /// snapshot of a running batch, whose robots are spread over their episodes; here they
    /// all start at once, and a fall comes seconds into an episode while a crossing is only
    /// judged at its time-out, so for one episode length the falls would demote with no
    /// promotion to balance them (a resumed crawl run lost 0.6 levels in six iterations so,
    /// issue 16). With [`Self::stagger_episode_ends`] the episodes' phases are spread by
    /// then, and the curriculum resumes as in a run that never stopped.
    ///
    /// # Errors
    /// [`EnvError::CurriculumLevel`] when `levels` holds a level this run does not have;
    /// nothing is changed then.
    pub fn start_at_levels(&mut self, levels: &CurriculumLevels) -> Result<usize, EnvError> {
        if !self.shared.crawl {
            return Ok(0);
        }
        let num_levels = self.shared.sim.total_curriculum_levels();
        if let Some(level) = levels.max_level().filter(|&level| level >= num_levels) {
            return Err(EnvError::CurriculumLevel { level, num_levels });
        }
        let mut moved = 0;
        for (env, slot) in self.slots.iter_mut().enumerate() {
            if slot.pinned.is_some() {
                continue;
            }
            // A run's counts are per kind, or per kind and traversal; either serves either
            // way of keeping levels: an environment with a traversal draws from its own
            // counts where the run has them, otherwise from its kind's, over all traversals.
            let own = slot.fixed_traversal.and_then(|traversal| {
                levels.sample_level(&curriculum_key(slot.kind, Some(traversal)), &mut slot.rng)
            });
            let drawn = own.or_else(|| levels.sample_kind_level(slot.kind.name(), &mut slot.rng));
            if let Some(level) = drawn {
                slot.level = level;
                reset_env(slot, &self.shared, &mut self.buffers, env);
                slot.curriculum_paused_steps = self.shared.max_episode_steps;
                moved += 1;
            }
        }
        Ok(moved)
    }

    /// Spreads the ends of the running episodes over one episode length, as in a batch that
    /// has been stepping for long (legged_gym's `init_at_random_ep_len`): each environment's
    /// current episode is given a length drawn uniformly from 1 ..= the episode length (its
    /// own random stream). A batch started all at once otherwise times out every episode at
    /// the same step, and its resets keep coming in waves, each wave's robots reaching their
    /// obstacles together. The curriculum judges a shortened episode against the time it
    /// was given. Pinned (evaluation) courses keep their full length. Meant for a
    /// batch that has not stepped yet; a training worker calls it once, after
    /// [`Self::start_at_levels`].
    pub fn stagger_episode_ends(&mut self) {
        let max_steps = self.shared.max_episode_steps;
        for slot in &mut self.slots {
            if slot.pinned.is_none() {
                slot.episode_limit_steps = slot.rng.random_range(1..=max_steps);
            }
        }
    }

    /// Puts environment `env` on `course` for good (evaluation): every episode from now on
    /// runs it with `traversal` and a command of `speed_m_s` through it (heading held), no
    /// curriculum; the environment is reset onto it now.
    ///
    /// # Errors
    /// [`EnvError::EnvIndex`] for a missing env, [`EnvError::Sim`] when the world cannot be
    /// built on the course.
    pub fn pin_course(
        &mut self,
        env: usize,
        course: TerrainCourse,
        traversal: Traversal,
        speed_m_s: f32,
    ) -> Result<(), EnvError> {
        let num_envs = self.slots.len();
        let slot = self
            .slots
            .get_mut(env)
            .ok_or(EnvError::EnvIndex { env, num_envs })?;
        slot.world = Go2World::new(&self.shared.robot, &self.shared.sim, &course.colliders)?;
        slot.kind = course.kind;
        slot.level = course.level;
        slot.course = course;
        slot.pinned = Some(PinnedCourse {
            traversal,
            speed_m_s,
        });
        reset_env(slot, &self.shared, &mut self.buffers, env);
        Ok(())
    }

    /// The course environment `env` is on, if it exists.
    pub fn course(&self, env: usize) -> Option<&TerrainCourse> {
        self.slots.get(env).map(|slot| &slot.course)
    }

    /// Resets every environment to a new episode (new pose, command, empty history) and
    /// writes the first observations; rewards, dones and time-outs read zero/false. Episodes
    /// cut short by this are not recorded in the summary.
    pub fn reset(&mut self) {
        for (env, slot) in self.slots.iter_mut().enumerate() {
            reset_env(slot, &self.shared, &mut self.buffers, env);
        }
    }

    /// The outputs of the last step (or of the reset): what the policy acts on next.
    pub fn output(&self) -> StepOutput<'_> {
        self.buffers.view()
    }

    /// Steps every environment by one policy step with `actions` (N × 12, row-major, the
    /// policy's raw outputs) and returns the outputs. Ended episodes are reset automatically.
    ///
    /// # Errors
    /// [`EnvError::ActionShape`] when `actions` is not N × 12, [`EnvError::NonFiniteAction`]
    /// when an action is NaN or infinite; nothing is stepped then.
    pub fn step(&mut self, actions: &[f32]) -> Result<StepOutput<'_>, EnvError> {
        self.step_with_physics(actions, Go2World::step)
    }

    /// [`BatchedEnv::step`] with the physics step of one world given as `physics` (always
    /// [`Go2World::step`] outside tests; the allocation test wraps it to tell the physics'
    /// allocations from the environment layer's).
    fn step_with_physics<F>(
        &mut self,
        actions: &[f32],
        physics: F,
    ) -> Result<StepOutput<'_>, EnvError>
    where
        F: Fn(&mut Go2World, &[f32; NUM_JOINTS]) + Sync,
    {
        let expected = self.slots.len() * NUM_JOINTS;
        if actions.len() != expected {
            return Err(EnvError::ActionShape {
                expected,
                actual: actions.len(),
            });
        }
        if let Some(index) = actions.iter().position(|a| !a.is_finite()) {
            return Err(EnvError::NonFiniteAction {
                env: index / NUM_JOINTS,
            });
        }
        let shared = &self.shared;
        let buffers = &mut self.buffers;
        let (ground_dim, space_dim) = (buffers.ground_dim, buffers.space_dim);
        match &self.pool {
            None => {
                for (env, (slot, action)) in self
                    .slots
                    .iter_mut()
                    .zip(actions.chunks_exact(NUM_JOINTS))
                    .enumerate()
                {
                    step_slot(slot, action, shared, &physics, buffers.row(env));
                }
            }
            Some(pool) => pool.install(|| {
                (
                    self.slots.par_iter_mut(),
                    actions.par_chunks_exact(NUM_JOINTS),
                    buffers.history.par_iter_mut(),
                    buffers.proprio.par_iter_mut(),
                    buffers.command.par_iter_mut(),
                    buffers.privileged.par_iter_mut(),
                    buffers.next_proprio.par_iter_mut(),
                    buffers.ground_scan.par_chunks_mut(ground_dim.max(1)),
                    buffers.space_scan.par_chunks_mut(space_dim.max(1)),
                    buffers.rewards.par_iter_mut(),
                    (
                        buffers.dones.par_iter_mut(),
                        buffers.timeouts.par_iter_mut(),
                    ),
                )
                    .into_par_iter()
                    .for_each(
                        |(
                            slot,
                            action,
                            history,
                            proprio,
                            command,
                            privileged,
                            next_proprio,
                            ground_scan,
                            space_scan,
                            reward,
                            (done, timeout),
                        )| {
                            let observation = ObservationOut {
                                history,
                                proprio,
                                command,
                                privileged,
                                ground_scan: &mut ground_scan[..ground_dim],
                                space_scan: &mut space_scan[..space_dim],
                            };
                            let row = RowOut {
                                observation,
                                next_proprio,
                                reward,
                                done,
                                timeout,
                            };
                            step_slot(slot, action, shared, &physics, row);
                        },
                    );
            }),
        }
        for slot in &mut self.slots {
            if let Some(finished) = slot.finished.take() {
                self.summary.record(&finished);
                if let Some(log) = &mut self.finished_log {
                    log.push(finished);
                }
            }
        }
        Ok(self.buffers.view())
    }

    /// Statistics of the episodes that ended since the last call, and starts a new summary
    /// (the trainer takes one per iteration).
    pub fn take_episode_summary(&mut self) -> EpisodeSummary {
        std::mem::take(&mut self.summary)
    }

    /// Keeps every finished episode (its end, level and [`CourseOutcome`]) for
    /// [`BatchedEnv::take_finished_episodes`]; off by default, as training needs only the
    /// summary.
    pub fn keep_finished_episodes(&mut self, keep: bool) {
        self.finished_log = keep.then(Vec::new);
    }

    /// The episodes finished since the last call (empty unless kept).
    pub fn take_finished_episodes(&mut self) -> Vec<FinishedEpisode> {
        self.finished_log
            .as_mut()
            .map(std::mem::take)
            .unwrap_or_default()
    }

    /// Sets the scale of the regularization penalties for the steps that follow: the worker
    /// passes [`common::curriculum::regularization_scale`] of the policy version it acts with.
    pub fn set_regularization_scale(&mut self, scale: f32) {
        self.shared.regularization_scale = scale;
    }

    /// The current command of every environment (physical units).
    pub fn commands(&self) -> impl ExactSizeIterator<Item = Command> + '_ {
        self.slots.iter().map(|slot| slot.command)
    }

    /// The world of environment `env` (read-only: state, scene queries), if it exists.
    pub fn world(&self, env: usize) -> Option<&Go2World> {
        self.slots.get(env).map(|slot| &slot.world)
    }

    /// The world of environment `env`, for domain randomization and pushes between steps.
    pub fn world_mut(&mut self, env: usize) -> Option<&mut Go2World> {
        self.slots.get_mut(env).map(|slot| &mut slot.world)
    }
}

/// Starts a new episode in `slot` outside a step: its first observations go to row `env`,
/// whose reward, done and time-out read zero/false.
fn reset_env(slot: &mut EnvSlot, shared: &Shared, buffers: &mut StepBuffers, env: usize) {
    reset_slot(slot, shared);
    let row = buffers.row(env);
    *row.next_proprio = write_first_observation(slot, shared, row.observation);
    *row.reward = 0.0;
    *row.done = false;
    *row.timeout = false;
}

/// The dims of the scan buffers per environment.
fn shared_view_dims(shared: &Shared) -> (usize, usize) {
    shared.view.map_or((0, 0), PrivilegedView::half_dims)
}

/// One policy step of one environment (see the module docs for the order).
fn step_slot<F>(slot: &mut EnvSlot, action: &[f32], shared: &Shared, physics: &F, row: RowOut<'_>)
where
    F: Fn(&mut Go2World, &[f32; NUM_JOINTS]),
{
    let (clipped, targets_rad) = joint_targets(&shared.default_joint_pos_rad, action, ACTION_CLIP);
    if shared.domain_randomization {
        slot.push.advance(&mut slot.world, &mut slot.rng);
    }
    physics(&mut slot.world, &targets_rad);
    let state = slot.world.state();
    slot.episode.steps += 1;

    let end = if all_finite(state) {
        let motion = BaseFrameMotion::from_state(state);
        let base_height_m = state.base_position_m[2] - ground_height_m(&slot.course, state);
        // The end is known before the reward: a fall pays the termination term.
        let end = episode_end(
            state,
            &motion,
            base_height_m,
            slot.episode.steps,
            slot.episode_limit_steps,
            shared,
        );
        let mut weighted = [0.0; NUM_REWARD_TERMS];
        let inputs = RewardInputs {
            state,
            base_lin_vel_m_s: motion.lin_vel_m_s,
            base_ang_vel_rad_s: motion.ang_vel_rad_s,
            projected_gravity: motion.projected_gravity,
            base_height_m,
            command: &slot.command,
            action: &clipped,
            terminated: end.is_some_and(|end| end != EpisodeEnd::TimeOut),
        };
        let reward = slot.tracker.compute(
            &inputs,
            &shared.reward,
            shared.regularization_scale,
            &mut weighted,
        );
        *row.reward = reward;
        let episode = &mut slot.episode;
        episode.return_sum += reward;
        for (sum, value) in episode.term_sums.iter_mut().zip(weighted) {
            *sum += value;
        }
        episode.tracking_metric_sum += common::tracking::tracking_metric(
            [motion.lin_vel_m_s[0], motion.lin_vel_m_s[1]],
            slot.command.lin_vel_xy_m_s,
        );

        // o_{t+1}: its last action is a_t (the tracker has just shifted it in). With an
        // observation delay the policy sees it interpolated towards o_t.
        let mut measured = [0.0; PROPRIO_DIM];
        write_proprioception(
            state,
            &motion,
            &shared.default_joint_pos_rad,
            slot.tracker.last_action(),
            &mut measured,
        );
        delay_observation(
            &measured,
            &slot.previous_proprio,
            slot.randomization.observation_delay_s,
            row.next_proprio,
        );
        slot.previous_proprio = measured;
        if end.is_none() {
            slot.history.push(row.next_proprio);
            row.observation
                .history
                .copy_from_slice(slot.history.as_slice());
            *row.observation.proprio = *row.next_proprio;
            write_privileged(state, &motion, base_height_m, row.observation.privileged);
            let yaw_rad = state.yaw_rad();
            hold_heading(slot, shared, yaw_rad);
            write_scans(
                slot,
                shared,
                row.observation.ground_scan,
                row.observation.space_scan,
            );
        }
        end
    } else {
        *row.reward = 0.0;
        *row.next_proprio = *row.observation.proprio;
        Some(EpisodeEnd::Diverged)
    };

    *row.done = end.is_some();
    *row.timeout = end == Some(EpisodeEnd::TimeOut);
    match end {
        None => {
            if slot
                .episode
                .steps
                .is_multiple_of(shared.command_resample_steps)
            {
                let yaw_rad = slot.world.state().yaw_rad();
                sample_command(slot, shared);
                hold_heading(slot, shared, yaw_rad);
            }
            slot.command.write_observation(row.observation.command);
        }
        Some(end) => {
            let walked_m = slot.world.state().base_position_m[0];
            let level_change = if end == EpisodeEnd::Diverged {
                // A world whose state went non-finite is rebuilt rather than trusted again
                // (crawl courses rebuild theirs at every reset anyway).
                if let Ok(world) = Go2World::new(&shared.robot, &shared.sim, &slot.course.colliders)
                {
                    slot.world = world;
                }
                None
            } else {
                let fell = end != EpisodeEnd::TimeOut;
                update_curriculum(slot, shared, walked_m, fell)
            };
            // Crawl and pinned courses have a traversal; flat ground has none.
            let course = slot.traversal.map(|traversal| CourseOutcome {
                traversal,
                walked_m,
                course_length_m: slot.course.length_m,
                speed_m_s: slot.course_speed_m_s,
                level_change,
            });
            slot.finished = Some(finish_episode(&slot.episode, end, &slot.course, course));
            reset_slot(slot, shared);
            write_first_observation(slot, shared, row.observation);
        }
    }
    slot.curriculum_paused_steps = slot.curriculum_paused_steps.saturating_sub(1);
}

/// A counting global allocator for the unit tests: counts the allocations made on a thread
/// while that thread has counting switched on (the no-allocation-per-step test).
#[cfg(test)]
#[allow(unsafe_code)]
mod counting_allocator {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    thread_local! {
        static COUNTING: Cell<bool> = const { Cell::new(false) };
        static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
    }

    /// Switches counting on this thread on or off.
    pub fn set_counting(on: bool) {
        COUNTING.with(|c| c.set(on));
    }

    /// Allocations counted on this thread so far.
    pub fn allocations() -> usize {
        ALLOCATIONS.with(Cell::get)
    }

    fn note() {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.with(|a| a.set(a.get() + 1));
        }
    }

    struct CountingAllocator;

    // SAFETY: every call is forwarded unchanged to `System`, which upholds the contract.
    unsafe impl GlobalAlloc for CountingAllocator {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            note();
            // SAFETY: the caller's layout, passed on.
            unsafe { System.alloc(layout) }
        }

        unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
            note();
            // SAFETY: as above.
            unsafe { System.alloc_zeroed(layout) }
        }

        unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
            note();
            // SAFETY: `ptr` came from `System` with `layout`, per the caller's contract.
            unsafe { System.realloc(ptr, layout, new_size) }
        }

        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            // SAFETY: as above.
            unsafe { System.dealloc(ptr, layout) }
        }
    }

    #[global_allocator]
    static GLOBAL: CountingAllocator = CountingAllocator;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::command::{course_command, wrapped_rad, HEADING_GAIN};
    use crate::env::curriculum::LevelChange;
    use crate::env::reset::{standing_base_height_m, RESET_DROP_HEIGHT_M};
    use crate::env::reward::RewardTerm;
    use common::layout::{PRIVILEGED_COLLISION, PRIVILEGED_SEGMENTS, PROPRIO_SEGMENTS};

    fn batch(num_envs: usize, sim: SimConfig, seed: u64) -> BatchedEnv {
        BatchedEnv::new(
            num_envs,
            &sim,
            &RewardConfig::default(),
            &RobotDescription::go2(),
            seed,
        )
        .expect("batch builds")
    }

    fn random_actions(num_envs: usize, step: usize, amplitude: f32) -> Vec<f32> {
        (0..num_envs * NUM_JOINTS)
            .map(|i| amplitude * (((i * 7919 + step * 104_729) % 2001) as f32 / 1000.0 - 1.0))
            .collect()
    }

    #[test]
    fn the_regularization_scale_reaches_the_step_rewards() {
        // Same seed, same actions: the physics is identical, only the penalties' scale differs.
        let reward = RewardConfig::paper();
        let make = || {
            BatchedEnv::new(
                2,
                &SimConfig::default(),
                &reward,
                &RobotDescription::go2(),
                9,
            )
            .expect("batch builds")
        };
        let (mut full, mut none) = (make(), make());
        none.set_regularization_scale(0.0);
        let step_reward = |env: &mut BatchedEnv, actions: &[f32]| -> f64 {
            let output = env.step(actions).expect("steps");
            output.rewards.iter().map(|r| f64::from(*r)).sum()
        };
        let (mut full_sum, mut none_sum) = (0.0f64, 0.0f64);
        for step in 0..20 {
            let actions = random_actions(2, step, 0.5);
            full_sum += step_reward(&mut full, &actions);
            none_sum += step_reward(&mut none, &actions);
        }
        assert!(
            none_sum > full_sum + 0.01,
            "without penalties {none_sum}, Table I {full_sum}"
        );
    }

    #[test]
    fn standing_height_of_the_home_pose_matches_the_keyframe() {
        let robot = RobotDescription::go2();
        let height = standing_base_height_m(&robot, &robot.home_pose.joint_pos_rad);
        assert!(
            (height - robot.home_pose.base_height_m).abs() < 0.02,
            "{height}"
        );
        let default_height = standing_base_height_m(&robot, &robot.default_joint_pos_rad());
        assert!((0.28..0.36).contains(&default_height), "{default_height}");
    }

    #[test]
    fn reset_observation_is_a_level_robot_at_its_default_pose() {
        let sim = SimConfig {
            reset_joint_pos_noise_rad: 0.0,
            ..SimConfig::default()
        };
        let env = batch(3, sim, 1);
        let out = env.output();
        for row in 0..3 {
            let proprio = &out.proprio[row * PROPRIO_DIM..(row + 1) * PROPRIO_DIM];
            let gravity = &proprio[PROPRIO_SEGMENTS[1].range()];
            assert!(
                gravity[0].abs() < 1e-5
                    && gravity[1].abs() < 1e-5
                    && (gravity[2] + 1.0).abs() < 1e-5
            );
            assert!(proprio[PROPRIO_SEGMENTS[2].range()]
                .iter()
                .all(|q| q.abs() < 1e-4));
            assert!(proprio[PROPRIO_SEGMENTS[4].range()]
                .iter()
                .all(|&a| a == 0.0));
            let history = &out.history[row * HISTORY_DIM..(row + 1) * HISTORY_DIM];
            for frame in history.chunks_exact(PROPRIO_DIM) {
                assert_eq!(frame, proprio);
            }
            let privileged = &out.privileged[row * PRIVILEGED_DIM..(row + 1) * PRIVILEGED_DIM];
            let height = privileged[PRIVILEGED_SEGMENTS[2].start];
            let expected =
                standing_base_height_m(&RobotDescription::go2(), &env.shared.default_joint_pos_rad)
                    + RESET_DROP_HEIGHT_M;
            assert!((height - expected).abs() < 1e-4, "{height} vs {expected}");
        }
        assert!(out.dones.iter().chain(out.timeouts).all(|&d| !d));
    }

    #[test]
    fn standing_robot_observes_gravity_down_and_carries_its_weight_on_its_feet() {
        let sim = SimConfig {
            reset_joint_pos_noise_rad: 0.0,
            ..SimConfig::default()
        };
        let mut env = batch(2, sim, 3);
        let zeros = vec![0.0; 2 * NUM_JOINTS];
        for _ in 0..150 {
            let out = env.step(&zeros).expect("steps");
            assert!(
                out.dones.iter().all(|&d| !d),
                "a standing robot must not terminate"
            );
            assert!(out.rewards.iter().all(|r| r.is_finite()));
        }
        let out = env.output();
        let robot = RobotDescription::go2();
        let default_pose = robot.default_joint_pos_rad();
        let weight_n = robot.total_mass_kg() * crate::sim::GRAVITY_M_S2;
        for row in 0..2 {
            let state = env.world(row).expect("env exists").state();
            let proprio = &out.proprio[row * PROPRIO_DIM..(row + 1) * PROPRIO_DIM];
            let gravity = &proprio[PROPRIO_SEGMENTS[1].range()];
            // Kp = 20 is soft: the legs sag under the weight and the trunk pitches by ~3°.
            assert!(
                gravity[0].abs() < 0.1 && gravity[1].abs() < 0.05 && gravity[2] < -0.99,
                "{gravity:?}"
            );
            for j in 0..NUM_JOINTS {
                let offset = proprio[PROPRIO_SEGMENTS[2].start + j];
                assert!((offset - (state.joint_pos_rad[j] - default_pose[j])).abs() < 1e-6);
                assert!(offset.abs() < 0.5, "joint {j} sags by {offset} rad");
                let velocity = proprio[PROPRIO_SEGMENTS[3].start + j];
                assert!((velocity - 0.05 * state.joint_vel_rad_s[j]).abs() < 1e-6);
            }
            let privileged = &out.privileged[row * PRIVILEGED_DIM..(row + 1) * PRIVILEGED_DIM];
            assert!(privileged[PRIVILEGED_COLLISION].iter().all(|&c| c == 0.0));
            let height = privileged[PRIVILEGED_SEGMENTS[2].start];
            assert!((height - state.base_position_m[2]).abs() < 1e-6);
            assert!((0.2..0.4).contains(&height), "base height {height}");
            let forces = &privileged[PRIVILEGED_SEGMENTS[3].range()];
            let scale = PRIVILEGED_SEGMENTS[3].scale;
            let vertical_n: f32 = forces.chunks_exact(3).map(|f| f[2]).sum::<f32>() / scale;
            assert!(
                (vertical_n - weight_n).abs() < 0.1 * weight_n,
                "feet carry {vertical_n} N of {weight_n} N"
            );
        }
    }

    #[test]
    fn time_outs_are_flagged_apart_and_reset_the_episode() {
        let sim = SimConfig {
            episode_length_s: 0.2,
            ..SimConfig::default()
        };
        let mut env = batch(3, sim, 5);
        let mut returns = [0.0f64; 3];
        for step in 1..=10 {
            let actions = random_actions(3, step, 0.3);
            let out = env.step(&actions).expect("steps");
            for (sum, reward) in returns.iter_mut().zip(out.rewards) {
                *sum += f64::from(*reward);
            }
            let ended = step == 10;
            assert!(
                out.dones.iter().all(|&d| d == ended),
                "step {step}: {:?}",
                out.dones
            );
            assert!(out.timeouts.iter().all(|&t| t == ended));
            if ended {
                for row in 0..3 {
                    // The decoder target is the pre-reset o_p (last action = this step's);
                    // the next observation is the new episode's (last action zero, history full).
                    let next = &out.next_proprio[row * PROPRIO_DIM..(row + 1) * PROPRIO_DIM];
                    let proprio = &out.proprio[row * PROPRIO_DIM..(row + 1) * PROPRIO_DIM];
                    assert_eq!(&next[30..42], &actions[row * 12..(row + 1) * 12]);
                    assert!(proprio[30..42].iter().all(|&a| a == 0.0));
                    let history = &out.history[row * HISTORY_DIM..(row + 1) * HISTORY_DIM];
                    assert!(history
                        .chunks_exact(PROPRIO_DIM)
                        .all(|frame| frame == proprio));
                }
            }
        }
        let summary = env.take_episode_summary();
        assert_eq!(
            (
                summary.episodes,
                summary.ended_by(EpisodeEnd::TimeOut),
                summary.ended_by(EpisodeEnd::Diverged)
            ),
            (3, 3, 0)
        );
        assert_eq!(summary.mean_length_steps(), Some(10.0));
        let mean_return = returns.iter().sum::<f64>() / 3.0;
        assert!((summary.mean_return().expect("episodes") - mean_return).abs() < 1e-4);
        // Σ of the per-term rates × duration is the return.
        let rates: f64 = RewardTerm::ALL
            .iter()
            .filter_map(|&t| summary.mean_term_rate_per_s(t))
            .sum();
        assert!(
            (rates * 0.2 - mean_return).abs() < 1e-4,
            "{rates} vs {mean_return}"
        );
        let tracking = summary.mean_tracking_lin_vel().expect("episodes");
        assert!(tracking > 0.0 && tracking <= 1.0);
        assert_eq!(env.take_episode_summary().episodes, 0);
    }

    #[test]
    fn terminations_are_not_time_outs() {
        // A floor above the robot ends every episode at its first step.
        let sim = SimConfig {
            terminate_base_height_m: 1.0,
            ..SimConfig::default()
        };
        let mut env = batch(2, sim, 9);
        let out = env.step(&random_actions(2, 0, 0.5)).expect("steps");
        assert_eq!(out.dones, &[true, true]);
        assert_eq!(out.timeouts, &[false, false]);
        let summary = env.take_episode_summary();
        assert_eq!(
            (summary.episodes, summary.ended_by(EpisodeEnd::BaseTooLow)),
            (2, 2)
        );
        assert_eq!(summary.mean_length_steps(), Some(1.0));
    }

    #[test]
    fn a_limp_robot_collapses_onto_its_trunk_and_terminates() {
        // No PD torque: the legs fold and the trunk lands on the ground.
        let sim = SimConfig {
            kp_n_m_per_rad: 0.0,
            kd_n_m_s_per_rad: 0.0,
            terminate_base_height_m: 0.0,
            ..SimConfig::default()
        };
        let mut env = batch(2, sim, 2);
        let zeros = vec![0.0; 2 * NUM_JOINTS];
        let mut steps_to_end = [None; 2];
        for step in 1..=100 {
            let out = env.step(&zeros).expect("steps");
            for (env_index, &done) in out.dones.iter().enumerate() {
                if done && steps_to_end[env_index].is_none() {
                    steps_to_end[env_index] = Some(step);
                    assert!(!out.timeouts[env_index]);
                }
            }
        }
        assert!(steps_to_end.iter().all(Option::is_some), "{steps_to_end:?}");
        let summary = env.take_episode_summary();
        assert!(
            summary.ended_by(EpisodeEnd::TrunkContact) >= 2,
            "{summary:?}"
        );
    }

    #[test]
    fn tilting_beyond_the_limit_terminates() {
        // A limit of 1 mrad is exceeded within a few steps of random actions.
        let sim = SimConfig {
            terminate_tilt_rad: 1e-3,
            ..SimConfig::default()
        };
        let mut env = batch(2, sim, 4);
        let mut ended = false;
        for step in 0..25 {
            let out = env.step(&random_actions(2, step, 1.0)).expect("steps");
            assert!(out.timeouts.iter().all(|&t| !t));
            ended |= out.dones.iter().any(|&d| d);
        }
        assert!(ended);
    }

    #[test]
    fn commands_are_resampled_within_an_episode() {
        let sim = SimConfig {
            command_resample_s: 0.1,
            zero_command_fraction: 0.0,
            command_min_lin_vel_m_s: 0.0,
            ..SimConfig::default()
        };
        let mut env = batch(2, sim, 11);
        let first: Vec<Command> = env.commands().collect();
        let zeros = vec![0.0; 2 * NUM_JOINTS];
        for step in 1..=5 {
            env.step(&zeros).expect("steps");
            let now: Vec<Command> = env.commands().collect();
            if step < 5 {
                assert_eq!(now, first);
            } else {
                assert!(now.iter().zip(&first).all(|(a, b)| a != b));
                let out = env.output();
                let mut expected = [0.0; COMMAND_DIM];
                now[1].write_observation(&mut expected);
                assert_eq!(&out.command[3..6], &expected);
            }
        }
    }

    #[test]
    fn a_seeded_batch_is_deterministic_and_threads_do_not_change_it() {
        let run = |seed: u64, threads: usize| {
            let sim = SimConfig {
                threads,
                episode_length_s: 0.3,
                ..SimConfig::default()
            };
            let mut env = batch(3, sim, seed);
            let mut trace = Vec::new();
            for step in 0..20 {
                let out = env.step(&random_actions(3, step, 0.5)).expect("steps");
                trace.extend_from_slice(out.history);
                trace.extend_from_slice(out.privileged);
                trace.extend_from_slice(out.command);
                trace.extend_from_slice(out.rewards);
            }
            trace.into_iter().map(f32::to_bits).collect::<Vec<u32>>()
        };
        let reference = run(21, 1);
        assert_eq!(reference, run(21, 1));
        assert_eq!(reference, run(21, 2));
        assert_ne!(reference, run(22, 1));
    }

    fn crawl(num_envs: usize, sim: SimConfig, seed: u64) -> BatchedEnv {
        batch(
            num_envs,
            SimConfig {
                terrain: TerrainPreset::CrawlMix,
                ..sim
            },
            seed,
        )
    }

    #[test]
    fn crawl_mix_points_the_command_through_the_course_and_scans_every_step() {
        let mut env = crawl(20, SimConfig::default(), 3);
        assert_eq!(env.scan_dims(), (720, 720));
        let kinds: Vec<TerrainKind> = env.terrain_levels().map(|(kind, _)| kind).collect();
        assert_eq!(kinds[0], TerrainKind::SlopeUp);
        assert_eq!(kinds[19], TerrainKind::FlatTunnel);
        let zero = vec![0.0; 20 * NUM_JOINTS];
        for _ in 0..3 {
            env.step(&zero).expect("steps");
        }
        let out = env.output();
        assert_eq!(out.ground_scan.len(), 20 * 720);
        assert!(out
            .ground_scan
            .iter()
            .chain(out.space_scan)
            .all(|r| (0.0..=1.0).contains(r)));
        // The scan is the one of the state the observation was taken in.
        let pattern = ScanPattern::new();
        let (mut ground, mut space) = (vec![0.0; 720], vec![0.0; 720]);
        for env_index in [0, 12, 19] {
            let world = env.world(env_index).expect("env");
            let state = world.state();
            pattern.polar_scan(
                world,
                state.base_position_m,
                state.base_orientation_xyzw,
                &mut ground,
                &mut space,
            );
            assert_eq!(&out.ground_scan[env_index * 720..][..720], &ground[..]);
            assert_eq!(&out.space_scan[env_index * 720..][..720], &space[..]);
        }
        // In a tunnel the ground is close below and, at the spawn point, the space is open
        // straight up; the linear command points along the course (+x) in the world.
        let flat_tunnel = 19;
        assert!(out.ground_scan[flat_tunnel * 720 + 719] < 0.4);
        for (env_index, command) in env.commands().enumerate() {
            let state = env.world(env_index).expect("env").state();
            let yaw = state.yaw_rad();
            let [vx, vy] = command.lin_vel_xy_m_s;
            let world_x = yaw.cos() * vx - yaw.sin() * vy;
            let world_y = yaw.sin() * vx + yaw.cos() * vy;
            if command.lin_speed_m_s() > 0.0 {
                assert!(world_x > 0.9 * command.lin_speed_m_s(), "env {env_index}");
                assert!(
                    world_y.abs() < 0.2 * command.lin_speed_m_s(),
                    "env {env_index}"
                );
            }
        }
    }

    #[test]
    fn course_speeds_come_from_their_own_range_in_every_traversal() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let draw_speeds = |sim: &SimConfig, traversal: Traversal, rng: &mut ChaCha8Rng| {
            (0..400)
                .map(|_| {
                    let (command, speed) = course_command(traversal, sim, rng);
                    let [dx, dy] = traversal.command_direction_base();
                    assert!((command.lin_vel_xy_m_s[0] - speed * dx).abs() < 1e-6);
                    assert!((command.lin_vel_xy_m_s[1] - speed * dy).abs() < 1e-6);
                    speed
                })
                .collect::<Vec<f32>>()
        };
        let table_ranges = SimConfig {
            zero_command_fraction: 0.0,
            ..SimConfig::default()
        };
        let own_range = SimConfig {
            course_speed_m_s: Some([0.5, 1.0]),
            ..table_ranges.clone()
        };
        for traversal in Traversal::ALL {
            let sideways = matches!(
                traversal,
                Traversal::LeftSideFirst | Traversal::RightSideFirst
            );
            let fastest = if sideways { 0.5 } else { 1.0 };
            let speeds = draw_speeds(&table_ranges, traversal, &mut rng);
            assert!(speeds.iter().all(|v| (0.1..=fastest).contains(v)));
            assert!(speeds.iter().any(|v| *v < 0.3), "{traversal:?} slow ones");
            let speeds = draw_speeds(&own_range, traversal, &mut rng);
            assert!(
                speeds.iter().all(|v| (0.5..=1.0).contains(v)),
                "{traversal:?}"
            );
            assert!(speeds.iter().any(|v| *v > 0.9), "{traversal:?} fast ones");
        }
    }

    /// Signed yaw from `slot`'s traversal heading to its base, wrapped to [−π, π).
    fn heading_error_rad(env: &BatchedEnv, env_index: usize) -> f32 {
        let slot = &env.slots[env_index];
        let traversal = slot.traversal.expect("a crawl course has a traversal");
        wrapped_rad(slot.world.state().yaw_rad() - traversal.yaw_rad())
    }

    #[test]
    fn a_spawn_yaw_offset_turns_the_robot_and_the_heading_control_asks_to_turn_back() {
        let limit = 1.0;
        let sim = SimConfig {
            course_spawn_yaw_offset_rad: limit,
            ..SimConfig::default()
        };
        let env = crawl(24, sim, 9);
        let errors: Vec<f32> = (0..24).map(|i| heading_error_rad(&env, i)).collect();
        assert!(errors.iter().all(|e| e.abs() <= limit + 1e-3), "{errors:?}");
        // Spread over the range, both ways.
        assert!(errors.iter().any(|&e| e > 0.5 * limit), "{errors:?}");
        assert!(errors.iter().any(|&e| e < -0.5 * limit), "{errors:?}");
        // ω_z turns the base back toward the traversal heading.
        for (env_index, command) in env.commands().enumerate() {
            let expected = (-HEADING_GAIN * errors[env_index]).clamp(-1.0, 1.0);
            assert!(
                (command.ang_vel_z_rad_s - expected).abs() < 1e-4,
                "env {env_index}: {command:?} vs {expected}"
            );
        }
        // Without the offset, and on pinned courses, the robot spawns on its heading.
        let on_heading = crawl(8, SimConfig::default(), 9);
        assert!((0..8).all(|i| heading_error_rad(&on_heading, i).abs() < 1e-4));
        let mut pinned_env = crawl(
            2,
            SimConfig {
                course_spawn_yaw_offset_rad: limit,
                ..SimConfig::default()
            },
            9,
        );
        for env_index in 0..2 {
            let course = TerrainCourse::generate(
                TerrainKind::FlatTunnel,
                0,
                LevelScale::table_ii(10),
                &mut ChaCha8Rng::seed_from_u64(env_index as u64),
            );
            pinned_env
                .pin_course(env_index, course, Traversal::LeftSideFirst, 0.4)
                .expect("pins");
            assert!(heading_error_rad(&pinned_env, env_index).abs() < 1e-4);
        }
    }

    #[test]
    fn the_curriculum_promotes_crossers_and_demotes_stallers() {
        let sim = SimConfig {
            episode_length_s: 0.1,
            curriculum_initial_max_level: 5,
            zero_command_fraction: 0.0,
            ..SimConfig::default()
        };
        let mut env = crawl(10, sim, 4);
        env.keep_finished_episodes(true);
        let before: Vec<usize> = env.terrain_levels().map(|(_, level)| level).collect();
        let first_kind = env.terrain_levels().next().expect("env").0;
        let zero = vec![0.0; 10 * NUM_JOINTS];
        for _ in 0..4 {
            env.step(&zero).expect("steps");
        }
        // Even environments are carried past their course's end before the last step.
        for env_index in (0..10).step_by(2) {
            let length = env.course(env_index).expect("env").length_m;
            let world = env.world_mut(env_index).expect("env");
            let joints = world.state().joint_pos_rad;
            let z = world.state().base_position_m[2] + 1.0;
            world.reset([length + 0.5, 0.0, z], 0.0, &joints);
        }
        let out = env.step(&zero).expect("steps");
        assert!(out.timeouts.iter().all(|t| *t), "every episode timed out");
        let after: Vec<usize> = env.terrain_levels().map(|(_, level)| level).collect();
        for env_index in 0..10 {
            if env_index % 2 == 0 {
                assert_eq!(after[env_index], before[env_index] + 1, "env {env_index}");
            } else {
                assert_eq!(after[env_index], before[env_index].saturating_sub(1));
            }
            assert_eq!(env.course(env_index).expect("env").level, after[env_index]);
        }
        // Each kept record says how its course went and what that did to its level.
        let finished = env.take_finished_episodes();
        assert_eq!(finished.len(), 10);
        for (env_index, episode) in finished.iter().enumerate() {
            let course = episode.course.expect("a crawl course");
            assert_eq!(episode.terrain_level, before[env_index]);
            if env_index % 2 == 0 {
                assert!(course.walked_m > course.course_length_m, "{course:?}");
                assert_eq!(course.level_change, Some(LevelChange::Promoted));
            } else {
                assert!(course.walked_m.abs() < 0.2, "{course:?}");
                assert_eq!(course.level_change, Some(LevelChange::Demoted));
            }
        }
        assert!(env.take_finished_episodes().is_empty());
        let summary = env.take_episode_summary();
        let counted: u32 = summary.terrain_level_counts().map(|(_, n)| n).sum();
        assert_eq!(counted, 10);
        let first = format!("{}/{}", first_kind.name(), before[0]);
        assert!(summary
            .terrain_level_counts()
            .any(|(name, _)| name == first));
    }

    /// The steps (1-based) at which each env's episodes end over `steps` zero-action steps,
    /// with whether each was a time-out.
    fn episode_ends(env: &mut BatchedEnv, steps: usize) -> Vec<Vec<(usize, bool)>> {
        let num_envs = env.num_envs();
        let mut ends = vec![Vec::new(); num_envs];
        let actions = vec![0.0; num_envs * NUM_JOINTS];
        for step in 1..=steps {
            let out = env.step(&actions).expect("steps");
            for (env_index, (&done, &timeout)) in out.dones.iter().zip(out.timeouts).enumerate() {
                if done {
                    ends[env_index].push((step, timeout));
                }
            }
        }
        ends
    }

    #[test]
    fn staggered_first_episodes_end_spread_over_one_episode_length_then_run_full() {
        // 20-step episodes, robots standing under a zero command (no falls, no level change).
        let sim = SimConfig {
            episode_length_s: 0.4,
            zero_command_fraction: 1.0,
            ..SimConfig::default()
        };
        let full = 20;
        let num_envs = 40;
        // Unstaggered, every episode of a fresh batch times out at the same step.
        let mut together = crawl(num_envs, sim.clone(), 8);
        let ends = episode_ends(&mut together, full);
        assert!(ends.iter().all(|e| e == &[(full, true)]), "{ends:?}");

        let mut staggered = crawl(num_envs, sim, 8);
        let levels: Vec<usize> = staggered.terrain_levels().map(|(_, l)| l).collect();
        staggered.stagger_episode_ends();
        let ends = episode_ends(&mut staggered, 2 * full);
        let mut first_ends = Vec::new();
        for env_ends in &ends {
            // A shortened first episode is a time-out (bootstrapped), and the next one runs
            // the whole length.
            let &[(first, true), (second, true), ..] = env_ends.as_slice() else {
                panic!("two time-outs expected: {env_ends:?}");
            };
            assert!((1..=full).contains(&first), "first end at {first}");
            assert_eq!(second, first + full);
            first_ends.push(first);
        }
        first_ends.sort_unstable();
        first_ends.dedup();
        assert!(
            first_ends.len() >= 12,
            "40 first episodes end at only {} distinct steps",
            first_ends.len()
        );
        // Some episodes end (and could be promoted) within the first quarter of an episode.
        assert!(first_ends[0] <= full / 4);
        // A zero command never demotes, whatever the time given.
        let after: Vec<usize> = staggered.terrain_levels().map(|(_, l)| l).collect();
        assert_eq!(after, levels);
    }

    #[test]
    fn episodes_ending_within_one_length_of_joining_a_run_move_no_level() {
        // 20-step episodes; standing robots commanded to walk are demoted when judged.
        let sim = SimConfig {
            episode_length_s: 0.4,
            zero_command_fraction: 0.0,
            ..SimConfig::default()
        };
        let num_envs = 16;
        let mut env = crawl(num_envs, sim, 12);
        env.keep_finished_episodes(true);
        let mut levels = CurriculumLevels::default();
        for kind in env
            .terrain_levels()
            .map(|(kind, _)| kind)
            .collect::<Vec<_>>()
        {
            levels.add(kind.name(), 5);
        }
        assert_eq!(env.start_at_levels(&levels).expect("levels"), num_envs);
        env.stagger_episode_ends();
        // Within one episode length every env ends exactly its (staggered) first episode:
        // none is judged, every level stays where it was drawn. (A run's robots would fall
        // here; these stand, so each env's episodes are the staggered one and a full one.)
        let ends = episode_ends(&mut env, 20);
        assert!(ends.iter().all(|e| e.len() == 1), "{ends:?}");
        let first = env.take_finished_episodes();
        assert_eq!(first.len(), num_envs);
        for episode in &first {
            assert_eq!(episode.course.expect("crawl course").level_change, None);
        }
        assert!(env.terrain_levels().all(|(_, level)| level == 5));
        // Ending after that, the second episodes are judged: standing still under a walking
        // command demotes.
        let ends = episode_ends(&mut env, 20);
        assert!(ends.iter().all(|e| e.len() == 1), "{ends:?}");
        for episode in env.take_finished_episodes() {
            let course = episode.course.expect("crawl course");
            assert_eq!(
                course.level_change,
                Some(LevelChange::Demoted),
                "{course:?}"
            );
        }
        assert!(env.terrain_levels().all(|(_, level)| level == 4));
    }

    #[test]
    fn traversal_shares_set_how_many_environments_keep_each_traversal() {
        let sim = SimConfig {
            curriculum_per_traversal: true,
            traversal_shares: [1.0, 1.0, 1.0, 2.0],
            ..SimConfig::default()
        };
        let env = crawl(20, sim, 3);
        let count = |traversal| {
            env.slots
                .iter()
                .filter(|slot| slot.fixed_traversal == Some(traversal))
                .count()
        };
        assert_eq!(count(Traversal::RightSideFirst), 8);
        for traversal in [
            Traversal::Forward,
            Traversal::Backward,
            Traversal::LeftSideFirst,
        ] {
            assert_eq!(count(traversal), 4, "{traversal:?}");
        }
    }

    #[test]
    fn per_traversal_environments_keep_their_traversal_and_count_their_level_under_it() {
        // 20-step episodes, all ending together.
        let sim = SimConfig {
            episode_length_s: 0.4,
            zero_command_fraction: 0.0,
            curriculum_initial_max_level: 5,
            curriculum_per_traversal: true,
            ..SimConfig::default()
        };
        let num_envs = 28;
        let mut env = crawl(num_envs, sim, 14);
        env.keep_finished_episodes(true);
        let traversals: Vec<Traversal> = env
            .slots
            .iter()
            .map(|slot| slot.traversal.expect("crawl"))
            .collect();
        // A quarter of the environments each, spread over the kinds.
        for traversal in Traversal::ALL {
            let count = traversals.iter().filter(|t| **t == traversal).count();
            assert_eq!(count, num_envs / 4, "{traversal:?}");
        }
        let flat: Vec<Traversal> = env
            .slots
            .iter()
            .filter(|slot| slot.kind == TerrainKind::FlatTunnel)
            .map(|slot| slot.fixed_traversal.expect("fixed"))
            .collect();
        assert!(flat.len() >= 4 && Traversal::ALL.iter().all(|t| flat.contains(t)));
        let before: Vec<usize> = env.slots.iter().map(|slot| slot.level).collect();
        for _ in 0..2 {
            let ends = episode_ends(&mut env, 20);
            assert!(ends.iter().all(|e| e == &[(20, true)]), "{ends:?}");
        }
        // Every episode ran the environment's own traversal, and each verdict moved its
        // level (two episodes per environment, recorded in env order per step).
        let finished = env.take_finished_episodes();
        assert_eq!(finished.len(), 2 * num_envs);
        let mut expected = before.clone();
        for (index, episode) in finished.iter().enumerate() {
            let env_index = index % num_envs;
            let course = episode.course.expect("crawl course");
            assert_eq!(course.traversal, traversals[env_index]);
            assert_eq!(episode.terrain_level, expected[env_index]);
            expected[env_index] = match course.level_change.expect("judged") {
                LevelChange::Promoted => expected[env_index] + 1,
                LevelChange::Demoted => expected[env_index].saturating_sub(1),
                LevelChange::Kept => expected[env_index],
            };
        }
        let after: Vec<usize> = env.slots.iter().map(|slot| slot.level).collect();
        assert_eq!(after, expected);
        assert_ne!(after, before, "no level moved");
        // Counted once per environment, under its kind and traversal.
        let counted = env.curriculum_levels();
        assert_eq!(counted.total(), num_envs as u64);
        let key = curriculum_key(env.slots[1].kind, Some(traversals[1]));
        assert!(counted.env_counts.contains_key(&key), "{counted:?}");
        assert!(!counted.env_counts.contains_key(env.slots[1].kind.name()));
    }

    #[test]
    fn per_kind_and_per_traversal_curricula_resume_into_each_other() {
        let per_traversal = SimConfig {
            curriculum_per_traversal: true,
            ..SimConfig::default()
        };
        let mut levels = CurriculumLevels::default();
        for kind in TerrainKind::ALL {
            levels.add(kind.name(), 5);
        }
        // Per-kind counts into a batch that keeps a traversal per environment: each draws
        // from its kind's counts.
        let mut env = crawl(12, per_traversal, 3);
        assert_eq!(env.start_at_levels(&levels).expect("levels"), 12);
        assert!(env.slots.iter().all(|slot| slot.level == 5));
        assert!(env.slots.iter().all(|slot| slot.course.level == 5));
        // Its per-traversal counts into a batch that keeps one level per kind.
        let counted = env.curriculum_levels();
        assert!(counted.env_counts.keys().all(|key| key.contains('/')));
        let mut shared = crawl(12, SimConfig::default(), 4);
        assert_eq!(shared.start_at_levels(&counted).expect("levels"), 12);
        assert!(shared.terrain_levels().all(|(_, level)| level == 5));
    }

    #[test]
    fn a_fresh_batch_starts_at_the_levels_it_is_handed() {
        let mut env = crawl(20, SimConfig::default(), 6);
        let kinds: Vec<TerrainKind> = env.terrain_levels().map(|(kind, _)| kind).collect();
        assert!(env.terrain_levels().all(|(_, level)| level == 0));
        let counted = env.curriculum_levels();
        assert_eq!(counted.total(), 20);
        assert_eq!(counted.mean_level(None), Some(0.0));
        // Flat tunnels all at level 5; stairs up half at 2, half at 3; other kinds absent.
        let mut levels = CurriculumLevels::default();
        levels.add(TerrainKind::FlatTunnel.name(), 5);
        levels.add(TerrainKind::StairsUp.name(), 2);
        levels.add(TerrainKind::StairsUp.name(), 3);
        let moved = env.start_at_levels(&levels).expect("levels of this run");
        let expected_moved = kinds
            .iter()
            .filter(|k| matches!(k, TerrainKind::FlatTunnel | TerrainKind::StairsUp))
            .count();
        assert!(expected_moved >= 4, "{kinds:?}");
        assert_eq!(moved, expected_moved);
        for (env_index, (kind, level)) in env.terrain_levels().enumerate() {
            match kind {
                TerrainKind::FlatTunnel => assert_eq!(level, 5),
                TerrainKind::StairsUp => assert!(level == 2 || level == 3),
                _ => assert_eq!(level, 0),
            }
            // The course was rebuilt at the new level, and the episode starts on it.
            assert_eq!(env.course(env_index).expect("env").level, level);
        }
        assert_eq!(
            env.curriculum_levels()
                .mean_level(Some(TerrainKind::FlatTunnel.name())),
            Some(5.0)
        );
        // A level this run does not have changes nothing.
        let before: Vec<usize> = env.terrain_levels().map(|(_, level)| level).collect();
        let mut too_high = CurriculumLevels::default();
        too_high.add(TerrainKind::FlatTunnel.name(), 10);
        let error = env.start_at_levels(&too_high).expect_err("10 levels");
        assert!(matches!(
            error,
            EnvError::CurriculumLevel {
                level: 10,
                num_levels: 10
            }
        ));
        let after: Vec<usize> = env.terrain_levels().map(|(_, level)| level).collect();
        assert_eq!(before, after);
    }

    #[test]
    fn domain_randomization_and_views_are_selected_by_config() {
        let sim = SimConfig {
            domain_randomization: true,
            scans: true,
            privileged_view: PrivilegedView::ElevationMap,
            ..SimConfig::default()
        };
        let mut env = batch(4, sim, 9);
        assert_eq!(env.scan_dims(), (187, 0));
        let robot = RobotDescription::go2();
        let masses: Vec<f32> = (0..4)
            .map(|i| {
                env.world(i)
                    .expect("env")
                    .body_mass_properties(0)
                    .expect("base")
                    .mass()
            })
            .collect();
        assert!(masses.iter().all(|m| (m - robot.base.mass_kg).abs() > 1e-4));
        assert!(masses.iter().all(|m| *m >= robot.base.mass_kg - 1.0 - 1e-4));
        env.step(&[0.0; 4 * NUM_JOINTS]).expect("steps");
        let height = env.world(0).expect("env").state().base_position_m[2];
        let out = env.output();
        assert_eq!(out.ground_scan.len(), 4 * 187);
        assert!(out.space_scan.is_empty());
        // Flat ground: every point lies a base height below the base.
        assert!(out.ground_scan[..187]
            .iter()
            .all(|h| (h - height).abs() < 1e-5));
        let plain = batch(1, SimConfig::default(), 9);
        assert_eq!(plain.scan_dims(), (0, 0));
        assert!(plain.output().ground_scan.is_empty());
    }

    #[test]
    fn a_seeded_crawl_batch_is_deterministic_across_threads() {
        let run = |threads: usize| {
            let sim = SimConfig {
                threads,
                episode_length_s: 0.2,
                domain_randomization: true,
                ..SimConfig::default()
            };
            let mut env = crawl(4, sim, 5);
            let mut trace = Vec::new();
            for step in 0..15 {
                let out = env.step(&random_actions(4, step, 0.5)).expect("steps");
                trace.extend_from_slice(out.history);
                trace.extend_from_slice(out.ground_scan);
                trace.extend_from_slice(out.space_scan);
                trace.extend_from_slice(out.rewards);
            }
            trace.into_iter().map(f32::to_bits).collect::<Vec<u32>>()
        };
        assert_eq!(run(1), run(2));
    }

    #[test]
    fn bad_actions_are_refused_before_stepping() {
        let mut env = batch(2, SimConfig::default(), 1);
        assert!(matches!(
            env.step(&[0.0; 5]),
            Err(EnvError::ActionShape {
                expected: 24,
                actual: 5
            })
        ));
        let mut actions = vec![0.0; 24];
        actions[13] = f32::NAN;
        assert!(matches!(
            env.step(&actions),
            Err(EnvError::NonFiniteAction { env: 1 })
        ));
        assert!(matches!(
            BatchedEnv::new(
                0,
                &SimConfig::default(),
                &RewardConfig::default(),
                &RobotDescription::go2(),
                1
            ),
            Err(EnvError::NoEnvironments)
        ));
    }

    #[test]
    fn the_environment_layer_does_not_allocate_per_step() {
        use super::counting_allocator::{allocations, set_counting};
        let sim = SimConfig {
            threads: 1,
            ..SimConfig::default()
        };
        let mut env = batch(4, sim, 7);
        // Counts everything but the physics (rapier allocates inside its pipeline step).
        let physics_uncounted = |world: &mut Go2World, targets: &[f32; NUM_JOINTS]| {
            set_counting(false);
            world.step(targets);
            set_counting(true);
        };
        let mut actions_per_step: Vec<Vec<f32>> =
            (0..40).map(|step| random_actions(4, step, 0.5)).collect();
        for actions in &actions_per_step[..10] {
            env.step(actions).expect("steps");
        }
        let before = allocations();
        set_counting(true);
        let mut ended = 0;
        for actions in &mut actions_per_step[10..] {
            let out = env
                .step_with_physics(actions, physics_uncounted)
                .expect("steps");
            ended += out.dones.iter().filter(|&&d| d).count();
            let summary = env.take_episode_summary();
            assert_eq!(summary.episodes as usize, 0);
        }
        set_counting(false);
        assert_eq!(ended, 0, "resets are not part of this check");
        assert_eq!(
            allocations() - before,
            0,
            "allocations in 30 steps of 4 envs"
        );
    }
}
