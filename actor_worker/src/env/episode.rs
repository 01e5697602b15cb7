//! Episode statistics: what each ended episode contributes to the trainer's per-iteration
//! logs (per-term reward rates, return, length, the tracking metric, how episodes ended).

use super::curriculum::LevelChange;
use super::reward::{RewardTerm, TermValues, NUM_REWARD_TERMS};
use super::slot::EpisodeAccumulator;
use crate::terrain::{TerrainCourse, TerrainKind, Traversal};
use common::config::MAX_CURRICULUM_LEVELS;
use common::layout::POLICY_DT_S;

/// Why an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EpisodeEnd {
    /// |roll| or |pitch| beyond `terminate_tilt_rad`.
    Tilt,
    /// Trunk or head pressed against the ground (contact force with an upward component),
    /// with `terminate_on_trunk_contact`.
    TrunkContact,
    /// Base lower than `terminate_base_height_m` above the terrain.
    BaseTooLow,
    /// The physics produced a non-finite state (counted; should never happen).
    Diverged,
    /// The episode reached `episode_length_s`: not a failure, bootstrapped.
    TimeOut,
}

impl EpisodeEnd {
    /// All reasons, in the order of [`EpisodeSummary::end_counts`].
    pub const ALL: [EpisodeEnd; 5] = [
        EpisodeEnd::Tilt,
        EpisodeEnd::TrunkContact,
        EpisodeEnd::BaseTooLow,
        EpisodeEnd::Diverged,
        EpisodeEnd::TimeOut,
    ];

    /// Name for logs.
    pub const fn name(self) -> &'static str {
        match self {
            EpisodeEnd::Tilt => "tilt",
            EpisodeEnd::TrunkContact => "trunk_contact",
            EpisodeEnd::BaseTooLow => "base_too_low",
            EpisodeEnd::Diverged => "diverged",
            EpisodeEnd::TimeOut => "time_out",
        }
    }
}

/// The statistics of one ended episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FinishedEpisode {
    /// Why it ended.
    pub end: EpisodeEnd,
    /// Policy steps it lasted.
    pub length_steps: u32,
    /// Undiscounted return Σ_t r_t.
    pub return_sum: f32,
    /// Per term: Σ_t weighted term ÷ episode duration (1/s), indexed by `RewardTerm as usize`.
    /// Dividing by the episode's own duration makes short and long episodes comparable (a
    /// rate per second of walking); legged_gym divides by the maximum episode length instead.
    pub term_rates_per_s: TermValues,
    /// Mean over the episode's steps of exp(−4‖v_xy − v_cmd‖²), unweighted (issue 5 §8).
    pub mean_tracking_lin_vel: f32,
    /// The terrain kind the episode ran on.
    pub terrain: TerrainKind,
    /// Its curriculum level (0 on flat ground).
    pub terrain_level: usize,
    /// On crawl courses: how it crossed its course, and what that did to its level.
    pub course: Option<CourseOutcome>,
}

/// How an episode on a crawl course went along the course (the curriculum's measure).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CourseOutcome {
    /// How the robot was turned to the course.
    pub traversal: Traversal,
    /// The base's displacement along the course (+x) over the episode (m).
    pub walked_m: f32,
    /// The distance that crosses the obstacle (m).
    pub course_length_m: f32,
    /// Commanded speed along the course (m/s).
    pub speed_m_s: f32,
    /// The curriculum's verdict; `None` on pinned (evaluation) courses, which keep theirs.
    pub level_change: Option<LevelChange>,
}

/// The curriculum verdicts an episode can get, in the order of
/// [`EpisodeSummary::course_verdicts`]: the three [`LevelChange`]s, and none (a pinned course,
/// or the pause after joining a run).
pub const COURSE_VERDICT_NAMES: [&str; 4] = ["promoted", "demoted", "kept", "unjudged"];

/// The index of `verdict` in [`COURSE_VERDICT_NAMES`].
pub const fn course_verdict_index(verdict: Option<LevelChange>) -> usize {
    match verdict {
        Some(LevelChange::Promoted) => 0,
        Some(LevelChange::Demoted) => 1,
        Some(LevelChange::Kept) => 2,
        None => 3,
    }
}

/// Sums over the episodes that ended since the summary was started; the trainer takes one
/// per iteration ([`crate::env::BatchedEnv::take_episode_summary`]) and reads the means.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeSummary {
    /// Episodes ended.
    pub episodes: u32,
    /// Episodes ended per reason, indexed by `EpisodeEnd as usize` ([`EpisodeEnd::ALL`]);
    /// `diverged` (a non-finite physics state) should stay 0.
    pub end_counts: [u32; EpisodeEnd::ALL.len()],
    /// Σ episode lengths (policy steps).
    pub length_steps_sum: u64,
    /// Σ returns.
    pub return_sum: f64,
    /// Σ per-term rates ([`FinishedEpisode::term_rates_per_s`]).
    pub term_rate_sums: [f64; NUM_REWARD_TERMS],
    /// Σ per-episode mean tracking metrics.
    pub tracking_lin_vel_sum: f64,
    /// Episodes ended per terrain kind (`TerrainKind as usize`) and curriculum level: the
    /// level distribution of the curriculum ([`EpisodeSummary::terrain_level_counts`]).
    pub terrain_levels: [[u32; MAX_CURRICULUM_LEVELS]; TerrainKind::COUNT],
    /// Crawl-course episodes per traversal (`Traversal as usize`, [`Traversal::ALL`]) and
    /// curriculum verdict ([`COURSE_VERDICT_NAMES`]): which ways through a course are learned.
    pub course_verdicts: [[u32; COURSE_VERDICT_NAMES.len()]; Traversal::ALL.len()],
    /// Σ distance walked along the course per traversal (m).
    pub course_walked_m_sums: [f64; Traversal::ALL.len()],
}

impl Default for EpisodeSummary {
    fn default() -> Self {
        Self {
            episodes: 0,
            end_counts: [0; EpisodeEnd::ALL.len()],
            length_steps_sum: 0,
            return_sum: 0.0,
            term_rate_sums: [0.0; NUM_REWARD_TERMS],
            tracking_lin_vel_sum: 0.0,
            terrain_levels: [[0; MAX_CURRICULUM_LEVELS]; TerrainKind::COUNT],
            course_verdicts: [[0; COURSE_VERDICT_NAMES.len()]; Traversal::ALL.len()],
            course_walked_m_sums: [0.0; Traversal::ALL.len()],
        }
    }
}

impl EpisodeSummary {
    /// Adds one ended episode.
    pub fn record(&mut self, episode: &FinishedEpisode) {
        self.episodes += 1;
        self.end_counts[episode.end as usize] += 1;
        self.length_steps_sum += u64::from(episode.length_steps);
        self.return_sum += f64::from(episode.return_sum);
        for (sum, rate) in self.term_rate_sums.iter_mut().zip(episode.term_rates_per_s) {
            *sum += f64::from(rate);
        }
        self.tracking_lin_vel_sum += f64::from(episode.mean_tracking_lin_vel);
        let level = episode.terrain_level.min(MAX_CURRICULUM_LEVELS - 1);
        self.terrain_levels[episode.terrain as usize][level] += 1;
        if let Some(course) = &episode.course {
            let traversal = course.traversal as usize;
            self.course_verdicts[traversal][course_verdict_index(course.level_change)] += 1;
            self.course_walked_m_sums[traversal] += f64::from(course.walked_m);
        }
    }

    /// The non-zero level counts as `("<terrain>/<level>", episodes)`, e.g.
    /// `("flat_tunnel/3", 12)`: the wire's `EpisodeStatistics::terrain_levels`.
    pub fn terrain_level_counts(&self) -> impl Iterator<Item = (String, u32)> + '_ {
        TerrainKind::ALL.iter().flat_map(move |kind| {
            self.terrain_levels[*kind as usize]
                .iter()
                .enumerate()
                .filter(|(_, count)| **count > 0)
                .map(move |(level, count)| (format!("{}/{level}", kind.name()), *count))
        })
    }

    /// The course verdicts as `"<traversal>/<verdict>" → episodes`, non-zero ones only (the
    /// wire's `course_verdicts`).
    pub fn course_verdict_counts(&self) -> impl Iterator<Item = (String, u32)> + '_ {
        Traversal::ALL.iter().flat_map(move |traversal| {
            COURSE_VERDICT_NAMES
                .iter()
                .zip(self.course_verdicts[*traversal as usize])
                .filter(|(_, count)| *count > 0)
                .map(move |(verdict, count)| (format!("{}/{verdict}", traversal.name()), count))
        })
    }

    /// Σ walked along the course per traversal name, for traversals with episodes (the
    /// wire's `course_walked_m_sums`).
    pub fn course_walked_m_sums_by_name(&self) -> impl Iterator<Item = (String, f64)> + '_ {
        Traversal::ALL
            .iter()
            .filter(|traversal| {
                self.course_verdicts[**traversal as usize]
                    .iter()
                    .any(|&n| n > 0)
            })
            .map(|traversal| {
                (
                    traversal.name().to_owned(),
                    self.course_walked_m_sums[*traversal as usize],
                )
            })
    }

    /// Adds another summary (e.g. from another worker).
    pub fn merge(&mut self, other: &EpisodeSummary) {
        self.episodes += other.episodes;
        for (count, other_count) in self.end_counts.iter_mut().zip(other.end_counts) {
            *count += other_count;
        }
        self.length_steps_sum += other.length_steps_sum;
        self.return_sum += other.return_sum;
        for (sum, value) in self.term_rate_sums.iter_mut().zip(other.term_rate_sums) {
            *sum += value;
        }
        self.tracking_lin_vel_sum += other.tracking_lin_vel_sum;
        for (mine, theirs) in self.terrain_levels.iter_mut().zip(&other.terrain_levels) {
            for (count, other_count) in mine.iter_mut().zip(theirs) {
                *count += other_count;
            }
        }
        for (mine, theirs) in self.course_verdicts.iter_mut().zip(&other.course_verdicts) {
            for (count, other_count) in mine.iter_mut().zip(theirs) {
                *count += other_count;
            }
        }
        for (sum, other_sum) in self
            .course_walked_m_sums
            .iter_mut()
            .zip(other.course_walked_m_sums)
        {
            *sum += other_sum;
        }
    }

    fn mean(&self, sum: f64) -> Option<f64> {
        (self.episodes > 0).then(|| sum / f64::from(self.episodes))
    }

    /// Episodes that ended for `end`.
    pub fn ended_by(&self, end: EpisodeEnd) -> u32 {
        self.end_counts[end as usize]
    }

    /// Mean episode length (policy steps); `None` without episodes.
    pub fn mean_length_steps(&self) -> Option<f64> {
        self.mean(self.length_steps_sum as f64)
    }

    /// Mean return; `None` without episodes.
    pub fn mean_return(&self) -> Option<f64> {
        self.mean(self.return_sum)
    }

    /// Mean per-second rate of one reward term; `None` without episodes.
    pub fn mean_term_rate_per_s(&self, term: RewardTerm) -> Option<f64> {
        self.mean(self.term_rate_sums[term as usize])
    }

    /// Mean of the per-episode tracking metric exp(−4‖v_xy − v_cmd‖²); `None` without episodes.
    pub fn mean_tracking_lin_vel(&self) -> Option<f64> {
        self.mean(self.tracking_lin_vel_sum)
    }

    /// Share of episodes that ended by time-out; `None` without episodes.
    pub fn timeout_fraction(&self) -> Option<f64> {
        self.mean(f64::from(self.ended_by(EpisodeEnd::TimeOut)))
    }
}

/// The statistics of an episode that just ended.
pub(super) fn finish_episode(
    episode: &EpisodeAccumulator,
    end: EpisodeEnd,
    terrain: &TerrainCourse,
    course: Option<CourseOutcome>,
) -> FinishedEpisode {
    let steps = episode.steps.max(1);
    let duration_s = steps as f32 * POLICY_DT_S;
    FinishedEpisode {
        course,
        end,
        length_steps: episode.steps,
        return_sum: episode.return_sum,
        term_rates_per_s: episode.term_sums.map(|sum| sum / duration_s),
        mean_tracking_lin_vel: episode.tracking_metric_sum / steps as f32,
        terrain: terrain.kind,
        terrain_level: terrain.level,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn end_reasons_index_their_counts() {
        for (index, end) in EpisodeEnd::ALL.iter().enumerate() {
            assert_eq!(*end as usize, index);
        }
    }

    #[test]
    fn means_average_over_episodes() {
        let mut summary = EpisodeSummary::default();
        assert_eq!(summary.mean_return(), None);
        let mut rates = [0.0; NUM_REWARD_TERMS];
        rates[RewardTerm::FootSlip as usize] = -0.2;
        let first = FinishedEpisode {
            end: EpisodeEnd::TimeOut,
            length_steps: 1000,
            return_sum: 10.0,
            term_rates_per_s: rates,
            mean_tracking_lin_vel: 0.8,
            terrain: TerrainKind::FlatTunnel,
            terrain_level: 3,
            course: None,
        };
        let second = FinishedEpisode {
            end: EpisodeEnd::Tilt,
            length_steps: 200,
            return_sum: 2.0,
            term_rates_per_s: [0.0; NUM_REWARD_TERMS],
            mean_tracking_lin_vel: 0.4,
            terrain: TerrainKind::Flat,
            terrain_level: 0,
            course: None,
        };
        summary.record(&first);
        summary.record(&second);
        assert_eq!(summary.episodes, 2);
        assert_eq!(summary.ended_by(EpisodeEnd::TimeOut), 1);
        assert_eq!(summary.ended_by(EpisodeEnd::Tilt), 1);
        assert_eq!(summary.mean_length_steps(), Some(600.0));
        assert_eq!(summary.mean_return(), Some(6.0));
        let slip = summary
            .mean_term_rate_per_s(RewardTerm::FootSlip)
            .expect("episodes");
        assert!((slip + 0.1).abs() < 1e-6);
        let tracking = summary.mean_tracking_lin_vel().expect("episodes");
        assert!((tracking - 0.6).abs() < 1e-6);
        assert_eq!(summary.timeout_fraction(), Some(0.5));
        let mut merged = EpisodeSummary::default();
        merged.merge(&summary);
        merged.merge(&summary);
        assert_eq!(merged.episodes, 4);
        assert_eq!(merged.ended_by(EpisodeEnd::Tilt), 2);
        assert_eq!(merged.mean_return(), Some(6.0));
        let levels: Vec<(String, u32)> = merged.terrain_level_counts().collect();
        assert_eq!(
            levels,
            vec![("flat_tunnel/3".to_owned(), 2), ("flat/0".to_owned(), 2)]
        );
    }
}
