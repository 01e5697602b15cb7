//! One environment's state between steps ([`EnvSlot`]) and the settings every environment
//! of a batch shares ([`Shared`]): what the reset, command, curriculum and termination
//! modules read and write.

use super::command::{Command, CommandSampler};
use super::episode::FinishedEpisode;
use super::randomize::{PushSchedule, RobotRandomization};
use super::reward::{RewardTracker, TermValues};
use super::scan::ScanPattern;
use crate::sim::{Go2World, RobotDescription, RobotState};
use crate::terrain::{TerrainCourse, TerrainKind, Traversal};
use common::config::{PrivilegedView, RewardConfig, SimConfig};
use common::layout::{NUM_JOINTS, PROPRIO_DIM};
use common::proprioception::ProprioHistory;
use rand_chacha::ChaCha8Rng;

/// Settings shared by all environments of a batch.
#[derive(Debug, Clone)]
pub(super) struct Shared {
    pub(super) sim: SimConfig,
    /// Crawl-mix courses with the curriculum (else flat ground).
    pub(super) crawl: bool,
    /// The privileged view taken with the observations, if scans are on.
    pub(super) view: Option<PrivilegedView>,
    pub(super) pattern: ScanPattern,
    pub(super) domain_randomization: bool,
    pub(super) reward: RewardConfig,
    /// The regularization curriculum's current scale ([`common::curriculum::regularization_scale`]).
    pub(super) regularization_scale: f32,
    pub(super) sampler: CommandSampler,
    pub(super) robot: RobotDescription,
    pub(super) default_joint_pos_rad: [f32; NUM_JOINTS],
    pub(super) joint_ranges_rad: [[f32; 2]; NUM_JOINTS],
    pub(super) reset_joint_noise_rad: f32,
    pub(super) max_episode_steps: u32,
    pub(super) command_resample_steps: u32,
    pub(super) terminate_tilt_rad: f32,
    pub(super) terminate_on_trunk_contact: bool,
    pub(super) terminate_base_height_m: f32,
}

/// Per-episode accumulators.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct EpisodeAccumulator {
    pub(super) steps: u32,
    pub(super) term_sums: TermValues,
    pub(super) return_sum: f32,
    pub(super) tracking_metric_sum: f32,
}

/// How a pinned course is run: the traversal and the commanded speed along the course.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct PinnedCourse {
    pub(super) traversal: Traversal,
    pub(super) speed_m_s: f32,
}

/// One environment: a world and everything an episode remembers.
pub(super) struct EnvSlot {
    pub(super) world: Go2World,
    /// The course the world was built on.
    pub(super) course: TerrainCourse,
    /// The terrain kind this environment trains on (fixed) and the curriculum level of its
    /// current course.
    pub(super) kind: TerrainKind,
    pub(super) level: usize,
    /// With `sim.curriculum_per_traversal`, the one traversal this environment runs (its
    /// level is then that traversal's); otherwise each episode draws one.
    pub(super) fixed_traversal: Option<Traversal>,
    /// How the robot is turned to the course (crawl mix only).
    pub(super) traversal: Option<Traversal>,
    /// Commanded speed along the course (m/s), for the curriculum's commanded distance.
    pub(super) course_speed_m_s: f32,
    /// A course fixed by [`BatchedEnv::pin_course`] (evaluation): kept across resets, with
    /// its traversal and speed, and no curriculum.
    pub(super) pinned: Option<PinnedCourse>,
    pub(super) randomization: RobotRandomization,
    pub(super) push: PushSchedule,
    /// Undelayed o_p of the previous step (the observation delay interpolates from it).
    pub(super) previous_proprio: [f32; PROPRIO_DIM],
    pub(super) rng: ChaCha8Rng,
    pub(super) command: Command,
    pub(super) tracker: RewardTracker,
    pub(super) history: ProprioHistory,
    pub(super) episode: EpisodeAccumulator,
    /// The policy steps this episode is given before it times out: the episode length, or
    /// less for a first episode shortened by [`BatchedEnv::stagger_episode_ends`].
    pub(super) episode_limit_steps: u32,
    /// Steps left during which ended episodes move no level: one episode length from
    /// [`BatchedEnv::start_at_levels`], 0 otherwise.
    pub(super) curriculum_paused_steps: u32,
    pub(super) finished: Option<FinishedEpisode>,
}

/// Height of the ground under the base (m), from the course's exact profile.
pub(super) fn ground_height_m(course: &TerrainCourse, state: &RobotState) -> f32 {
    let [x, y, _] = state.base_position_m;
    course.ground.height_m(x, y)
}
