//! Per-iteration metrics: one JSON object per line in `runs/<name>/metrics.jsonl`, the same
//! values on the `metrics` key, and the progress line on the terminal.
//!
//! Top-level keys (always present): `iteration`, `wall_s`, `env_steps`, `tracking_lin_vel`,
//! `mean_reward`, `policy_lag`, `collect_s`, `learn_s`. Namespaced keys follow CleanRL:
//! `losses/…` (PPO and estimator losses), `charts/…`, `episode/…` (per-term reward rates over
//! the recent-episode window), `bus/…` (refused and lost messages).
//!
//! `tracking_lin_vel` is the per-step exp(−4‖v_xy − v_cmd‖²) (issue 5 §8) averaged over every
//! environment step of the iteration's batch, computed from the privileged base velocity and
//! the command in the chunks; `episode/tracking_lin_vel` is the same term averaged per episode
//! over the last ≥ 100 finished episodes (it lags: an episode lasts 20 s).

use crate::link::ReceiveCounters;
use crate::ppo::UpdateStats;
use common::layout::{
    COMMAND_DIM, COMMAND_SEGMENTS, PRIVILEGED_BASE_LIN_VEL, PRIVILEGED_DIM, PRIVILEGED_SEGMENTS,
};
use common::wire::{CurriculumLevels, EpisodeStatistics, TrajectoryChunk};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

/// Mean over every step of the chunks of [`common::tracking::tracking_metric`], the state
/// after each action against the command it was taken under (frames 1..=T against 0..T).
pub fn batch_tracking_lin_vel<'a>(chunks: impl IntoIterator<Item = &'a TrajectoryChunk>) -> f64 {
    let velocity_scale = PRIVILEGED_SEGMENTS[0].scale;
    let command_scale = COMMAND_SEGMENTS[0].scale;
    let mut sum = 0.0f64;
    let mut count = 0usize;
    for chunk in chunks {
        let n = chunk.num_envs as usize;
        for step in 0..chunk.num_steps as usize {
            for env in 0..n {
                let after = (step + 1) * n + env;
                // After a done, frame t+1 is already the next episode's first state.
                if chunk.dones[step * n + env] != 0 {
                    continue;
                }
                let velocity = &chunk.privileged[after * PRIVILEGED_DIM..][PRIVILEGED_BASE_LIN_VEL];
                let command = &chunk.command[(step * n + env) * COMMAND_DIM..][..2];
                sum += f64::from(common::tracking::tracking_metric(
                    [velocity[0] / velocity_scale, velocity[1] / velocity_scale],
                    [command[0] / command_scale, command[1] / command_scale],
                ));
                count += 1;
            }
        }
    }
    if count == 0 {
        f64::NAN
    } else {
        sum / count as f64
    }
}

/// The spread of the privileged view that reached the learner, per half (ground, space):
/// the population standard deviation over every value of the chunks' first frames. A half
/// the critic would see as a constant (a worker that sent none, read as 1 m) gives 0; a half
/// without values (the elevation map's space half) gives 0 too.
pub fn batch_privileged_view_std<'a>(
    chunks: impl IntoIterator<Item = &'a TrajectoryChunk>,
) -> (f64, f64) {
    let mut sums = [(0.0f64, 0.0f64, 0usize); 2];
    for chunk in chunks {
        let n = chunk.num_envs as usize;
        let halves = [
            (&chunk.ground_scan, chunk.ground_scan_dim as usize),
            (&chunk.space_scan, chunk.space_scan_dim as usize),
        ];
        for ((values, dim), (sum, sum_squares, count)) in halves.into_iter().zip(&mut sums) {
            for &value in values.iter().take(n * dim) {
                let value = f64::from(value);
                *sum += value;
                *sum_squares += value * value;
                *count += 1;
            }
        }
    }
    let std = |(sum, sum_squares, count): (f64, f64, usize)| {
        if count == 0 {
            return 0.0;
        }
        let mean = sum / count as f64;
        (sum_squares / count as f64 - mean * mean).max(0.0).sqrt()
    };
    (std(sums[0]), std(sums[1]))
}

/// The episode-weighted mean of `value(level)` per terrain kind over the window's episodes,
/// from the `"<terrain>/<level>" → count` map the workers send (plus `all` over every kind);
/// malformed keys are skipped.
fn per_kind_level_mean(
    episodes: &EpisodeStatistics,
    value: impl Fn(usize) -> f64,
) -> BTreeMap<String, f64> {
    let mut sums: BTreeMap<String, (f64, f64)> = BTreeMap::new();
    for (key, &count) in &episodes.terrain_levels {
        let Some((kind, level)) = key.rsplit_once('/') else {
            continue;
        };
        let Ok(level) = level.parse::<usize>() else {
            continue;
        };
        for name in [kind, "all"] {
            let entry = sums.entry(name.to_owned()).or_default();
            entry.0 += value(level) * f64::from(count);
            entry.1 += f64::from(count);
        }
    }
    sums.into_iter()
        .filter(|(_, (_, count))| *count > 0.0)
        .map(|(kind, (sum, count))| (kind, sum / count))
        .collect()
}

/// Mean curriculum level per terrain kind over the window's episodes (plus `all`).
pub fn mean_terrain_levels(episodes: &EpisodeStatistics) -> BTreeMap<String, f64> {
    per_kind_level_mean(episodes, |level| level as f64)
}

/// Share of the window's episodes per terrain kind (plus `all`) that ran on Table II's
/// levels, i.e. at or above `entry_levels` (`sim.curriculum_entry_levels`): how much of the
/// batch has left the entry levels for the paper's terrains.
pub fn table_ii_shares(episodes: &EpisodeStatistics, entry_levels: usize) -> BTreeMap<String, f64> {
    per_kind_level_mean(episodes, |level| f64::from(u8::from(level >= entry_levels)))
}

/// Per traversal of the window's crawl-course episodes (from the workers'
/// `"<traversal>/<verdict>"` counts): `<traversal>_promoted_fraction` and
/// `<traversal>_demoted_fraction` over its judged episodes, and `<traversal>_walked_m`, the
/// mean distance walked along the course. Which ways through a course the policy has learned
/// shows here first (a level is shared by the four traversals). Malformed keys are skipped.
pub fn course_traversal_metrics(episodes: &EpisodeStatistics) -> BTreeMap<String, f64> {
    // Per traversal: (promoted, demoted, judged, all episodes).
    let mut counts: BTreeMap<&str, [f64; 4]> = BTreeMap::new();
    for (key, &count) in &episodes.course_verdicts {
        let Some((traversal, verdict)) = key.rsplit_once('/') else {
            continue;
        };
        let entry = counts.entry(traversal).or_default();
        let count = f64::from(count);
        match verdict {
            "promoted" => entry[0] += count,
            "demoted" => entry[1] += count,
            "kept" => {}
            "unjudged" => {
                entry[3] += count;
                continue;
            }
            _ => continue,
        }
        entry[2] += count;
        entry[3] += count;
    }
    let mut metrics = BTreeMap::new();
    for (traversal, [promoted, demoted, judged, all]) in &counts {
        if *judged > 0.0 {
            metrics.insert(format!("{traversal}_promoted_fraction"), promoted / judged);
            metrics.insert(format!("{traversal}_demoted_fraction"), demoted / judged);
        }
        if let Some(walked) = episodes.course_walked_m_sums.get(*traversal) {
            if *all > 0.0 {
                metrics.insert(format!("{traversal}_walked_m"), walked / all);
            }
        }
    }
    metrics
}

/// One line of `metrics.jsonl`.
#[derive(Debug, Clone)]
pub struct IterationRecord {
    /// Every value by name (top-level and namespaced).
    pub values: BTreeMap<String, f64>,
}

/// What one iteration measured, gathered for [`IterationRecord::new`].
#[derive(Debug, Clone, Copy)]
pub struct IterationInputs<'a> {
    /// Learner iteration (1-based after the first update).
    pub iteration: u64,
    /// Wall time since the run started (s), resumes included.
    pub wall_s: f64,
    /// Environment steps consumed so far.
    pub env_steps: u64,
    /// Time spent waiting for the batch (s).
    pub collect_s: f64,
    /// Time spent in the update (s).
    pub learn_s: f64,
    /// Mean versions behind of the batch's chunks.
    pub policy_lag: f64,
    /// Per-step tracking over the batch ([`batch_tracking_lin_vel`]).
    pub tracking_lin_vel: f64,
    /// Spread of the privileged view's ground and space halves over the batch
    /// ([`batch_privileged_view_std`]): `inputs/ground_scan_std`, `inputs/space_scan_std`.
    pub privileged_view_std: (f64, f64),
    /// Workers alive.
    pub live_workers: usize,
    /// Recent-episode window.
    pub episodes: &'a EpisodeStatistics,
    /// The update's statistics.
    pub update: &'a UpdateStats,
    /// The link's counters.
    pub counters: &'a ReceiveCounters,
    /// Env steps in this iteration's batch.
    pub batch_env_steps: usize,
    /// The regularization curriculum's scale (`common::curriculum::regularization_scale`) of the
    /// policy version the update started from; the batch's chunks are at most
    /// `bus.max_policy_lag` versions older.
    pub regularization_scale: f64,
    /// `sim.curriculum_entry_levels`: with entry levels the record also holds each kind's
    /// [`table_ii_shares`].
    pub curriculum_entry_levels: usize,
    /// The run's curriculum levels now ([`crate::curriculum::RunCurriculum::current`]):
    /// `curriculum/env_mean_level` and `curriculum/<kind>_env_level`, the mean level over
    /// the environments (where the training distribution is; the `_mean_level` keys are over
    /// the window's finished episodes).
    pub curriculum: &'a CurriculumLevels,
}

impl IterationRecord {
    /// Gathers an iteration's values.
    pub fn new(inputs: IterationInputs<'_>) -> Self {
        let mut values = BTreeMap::new();
        let mut put = |name: &str, value: f64| {
            values.insert(name.to_owned(), value);
        };
        put("iteration", inputs.iteration as f64);
        put("wall_s", inputs.wall_s);
        put("env_steps", inputs.env_steps as f64);
        put("collect_s", inputs.collect_s);
        put("learn_s", inputs.learn_s);
        put("policy_lag", inputs.policy_lag);
        put("tracking_lin_vel", inputs.tracking_lin_vel);
        put("inputs/ground_scan_std", inputs.privileged_view_std.0);
        put("inputs/space_scan_std", inputs.privileged_view_std.1);
        put("charts/regularization_scale", inputs.regularization_scale);
        let episodes = inputs.episodes;
        let per_episode = |sum: f64| {
            if episodes.episodes == 0 {
                f64::NAN
            } else {
                sum / f64::from(episodes.episodes)
            }
        };
        put("mean_reward", per_episode(episodes.return_sum));
        put(
            "episode/tracking_lin_vel",
            per_episode(episodes.tracking_lin_vel_sum),
        );
        put(
            "episode/length_steps",
            per_episode(episodes.length_steps_sum as f64),
        );
        put(
            "episode/timeout_fraction",
            per_episode(f64::from(episodes.timeouts)),
        );
        put("episode/count_in_window", f64::from(episodes.episodes));
        for (reason, count) in &episodes.end_counts {
            put(
                &format!("episode/end_{reason}_fraction"),
                per_episode(f64::from(*count)),
            );
        }
        for (kind, mean_level) in mean_terrain_levels(episodes) {
            put(&format!("curriculum/{kind}_mean_level"), mean_level);
        }
        if let Some(mean) = inputs.curriculum.mean_level(None) {
            put("curriculum/env_mean_level", mean);
            for kind in inputs.curriculum.env_counts.keys() {
                if let Some(mean) = inputs.curriculum.mean_level(Some(kind)) {
                    put(&format!("curriculum/{kind}_env_level"), mean);
                }
            }
        }
        if inputs.curriculum_entry_levels > 0 {
            for (kind, share) in table_ii_shares(episodes, inputs.curriculum_entry_levels) {
                put(&format!("curriculum/{kind}_table_ii_share"), share);
            }
        }
        for (name, value) in course_traversal_metrics(episodes) {
            put(&format!("course/{name}"), value);
        }
        for (term, sum) in &episodes.reward_term_rate_sums {
            put(&format!("episode/reward_{term}_per_s"), per_episode(*sum));
        }
        let step_time = inputs.collect_s + inputs.learn_s;
        put(
            "charts/env_steps_per_s",
            inputs.batch_env_steps as f64 / step_time.max(1e-9),
        );
        put("charts/live_workers", inputs.live_workers as f64);
        for (name, value) in inputs.update.metrics() {
            put(name, value);
        }
        let counters = inputs.counters;
        put("bus/accepted_chunks", counters.accepted as f64);
        put("bus/malformed", counters.malformed as f64);
        put("bus/foreign_run", counters.foreign_run as f64);
        put("bus/wrong_length", counters.wrong_length as f64);
        put("bus/stale", counters.stale as f64);
        put("bus/previous_learner", counters.previous_learner as f64);
        put("bus/lost", counters.lost as f64);
        put("bus/duplicate", counters.duplicate as f64);
        for (worker_id, accepted) in &counters.accepted_by_worker {
            put(
                &format!("bus/accepted_chunks_worker_{worker_id}"),
                *accepted as f64,
            );
        }
        Self { values }
    }

    fn value(&self, name: &str) -> f64 {
        self.values.get(name).copied().unwrap_or(f64::NAN)
    }

    /// The terminal line: iteration, throughput, reward, tracking, lag, time split.
    pub fn progress_line(&self) -> String {
        format!(
            "it {:>5} | {:>9.0} steps | {:>6.0} steps/s | reward {:>7.3} | tracking {:.3} (episodes {:.3}) | lag {:.2} | collect {:.2}s learn {:.2}s | kl {:.4} lr {:.1e}",
            self.value("iteration"),
            self.value("env_steps"),
            self.value("charts/env_steps_per_s"),
            self.value("mean_reward"),
            self.value("tracking_lin_vel"),
            self.value("episode/tracking_lin_vel"),
            self.value("policy_lag"),
            self.value("collect_s"),
            self.value("learn_s"),
            self.value("losses/approx_kl"),
            self.value("charts/learning_rate"),
        )
    }

    /// The JSON line (non-finite values are written as `null`).
    pub fn to_json_line(&self) -> String {
        let object: serde_json::Map<String, serde_json::Value> = self
            .values
            .iter()
            .map(|(name, &value)| {
                let json = serde_json::Number::from_f64(value)
                    .map_or(serde_json::Value::Null, serde_json::Value::Number);
                (name.clone(), json)
            })
            .collect();
        serde_json::Value::Object(object).to_string()
    }
}

/// Appends records to `metrics.jsonl`, flushing each line so a crash loses nothing.
pub struct MetricsLog {
    file: std::fs::File,
}

impl MetricsLog {
    /// Opens (appending) the log at `path`.
    ///
    /// # Errors
    /// When the file cannot be opened.
    pub fn open(path: &Path) -> std::io::Result<Self> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)?;
        Ok(Self { file })
    }

    /// Appends one record.
    ///
    /// # Errors
    /// When the write fails.
    pub fn append(&mut self, record: &IterationRecord) -> std::io::Result<()> {
        writeln!(self.file, "{}", record.to_json_line())?;
        self.file.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_privileged_view_spread_is_per_half_over_the_first_frames() {
        // Two envs, one step: frames 0 and 1. The ground half's first frame holds 1 and 3
        // (std 1), its second frame 100 (not counted); the space half is empty.
        let chunk = TrajectoryChunk {
            num_envs: 2,
            num_steps: 1,
            ground_scan_dim: 1,
            space_scan_dim: 0,
            ground_scan: vec![1.0, 3.0, 100.0, 100.0],
            ..TrajectoryChunk::default()
        };
        assert_eq!(batch_privileged_view_std([&chunk]), (1.0, 0.0));
        // A constant half, as a worker that sends none would read: no spread.
        let constant = TrajectoryChunk {
            ground_scan: vec![1.0; 4],
            ..chunk
        };
        assert_eq!(batch_privileged_view_std([&constant]), (0.0, 0.0));
        assert_eq!(batch_privileged_view_std([]), (0.0, 0.0));
    }

    #[test]
    fn course_metrics_per_traversal_over_judged_episodes() {
        let episodes = EpisodeStatistics {
            episodes: 10,
            course_verdicts: BTreeMap::from([
                ("forward/promoted".to_owned(), 1),
                ("forward/demoted".to_owned(), 2),
                ("forward/kept".to_owned(), 1),
                ("forward/unjudged".to_owned(), 1),
                ("backward/promoted".to_owned(), 5),
                ("bad key".to_owned(), 7),
            ]),
            course_walked_m_sums: BTreeMap::from([
                ("forward".to_owned(), 5.0),
                ("backward".to_owned(), 12.5),
            ]),
            ..EpisodeStatistics::default()
        };
        let metrics = course_traversal_metrics(&episodes);
        assert_eq!(metrics["forward_promoted_fraction"], 0.25);
        assert_eq!(metrics["forward_demoted_fraction"], 0.5);
        assert_eq!(metrics["forward_walked_m"], 1.0);
        assert_eq!(metrics["backward_promoted_fraction"], 1.0);
        assert_eq!(metrics["backward_walked_m"], 2.5);
        assert_eq!(metrics.len(), 6);
    }

    #[test]
    fn mean_terrain_levels_per_kind_and_overall() {
        let episodes = EpisodeStatistics {
            terrain_levels: BTreeMap::from([
                ("flat_tunnel/2".to_owned(), 3),
                ("flat_tunnel/4".to_owned(), 1),
                ("stairs_up/0".to_owned(), 4),
                ("malformed".to_owned(), 9),
            ]),
            ..EpisodeStatistics::default()
        };
        let levels = mean_terrain_levels(&episodes);
        assert_eq!(levels["flat_tunnel"], 2.5);
        assert_eq!(levels["stairs_up"], 0.0);
        assert_eq!(levels["all"], 10.0 / 8.0);
        assert_eq!(levels.len(), 3);
        // With 3 entry levels only the flat tunnel's level-4 episode ran on Table II.
        let shares = table_ii_shares(&episodes, 3);
        assert_eq!(shares["flat_tunnel"], 0.25);
        assert_eq!(shares["stairs_up"], 0.0);
        assert_eq!(shares["all"], 1.0 / 8.0);
        assert_eq!(table_ii_shares(&episodes, 0)["all"], 1.0);
    }
}
