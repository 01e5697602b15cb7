//! `actor_worker mix`: a policy on the training mix, at the levels the terrain curriculum
//! gives it, with the training run's own commands, randomization and pushes. Per terrain kind
//! and per traversal it reports how episodes end, how far the robots walk against how long the
//! courses are, and how often the curriculum promotes and demotes them: the answer to "why do
//! the levels not rise" (issue #6) that the training metrics' mean levels alone do not give.
//!
//! The policy acts deterministically (the action mean), as in evaluation; training samples.

use crate::env::curriculum::LevelChange;
use crate::env::{BatchedEnv, EpisodeEnd, FinishedEpisode};
use crate::offline::eval::{act_deterministically, EvalError};
use crate::sim::RobotDescription;
use crate::terrain::{TerrainKind, Traversal};
use common::config::{RunConfig, TerrainPreset};
use common::layout::{NUM_JOINTS, POLICY_DT_S};
use common::nn::{PolicyNetworks, PolicyWorkspace};
use serde::Serialize;
use std::fmt::Write as _;

/// What to run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MixOptions {
    /// Environments, spread over the kinds in the mix's proportions.
    pub robots: usize,
    /// Simulated time (s); episodes still running at the end are not counted.
    pub duration_s: f32,
    /// Seed of the batch.
    pub seed: u64,
    /// Keep the run's domain randomization and pushes (as in training).
    pub domain_randomization: bool,
}

impl Default for MixOptions {
    fn default() -> Self {
        Self {
            robots: 140,
            duration_s: 60.0,
            seed: 7,
            domain_randomization: true,
        }
    }
}

/// Statistics of a group of episodes (one terrain kind, one traversal, or all).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct EpisodeGroup {
    /// The group's name (a terrain kind, a traversal, or `all`).
    pub name: String,
    /// Episodes that ended.
    pub episodes: usize,
    /// Mean curriculum level they ran at.
    pub mean_level: f32,
    /// Share of episodes per end reason ([`EpisodeEnd::name`]), in [`EpisodeEnd::ALL`] order.
    pub end_fractions: Vec<(&'static str, f32)>,
    /// Mean displacement along the course (m).
    pub mean_walked_m: f32,
    /// Mean distance that crosses the course (m).
    pub mean_course_length_m: f32,
    /// Mean commanded speed along the course (m/s).
    pub mean_speed_m_s: f32,
    /// Share promoted by the curriculum.
    pub promoted_fraction: f32,
    /// Share demoted.
    pub demoted_fraction: f32,
}

impl EpisodeGroup {
    fn of<'a>(name: &str, episodes: impl Iterator<Item = &'a FinishedEpisode>) -> Self {
        let mut group = Self {
            name: name.to_owned(),
            end_fractions: EpisodeEnd::ALL
                .iter()
                .map(|end| (end.name(), 0.0))
                .collect(),
            ..Self::default()
        };
        let mut ends = [0usize; EpisodeEnd::ALL.len()];
        let (mut promoted, mut demoted) = (0usize, 0usize);
        for episode in episodes {
            let Some(course) = episode.course else {
                continue;
            };
            group.episodes += 1;
            group.mean_level += episode.terrain_level as f32;
            ends[episode.end as usize] += 1;
            if course.walked_m.is_finite() {
                group.mean_walked_m += course.walked_m;
            }
            group.mean_course_length_m += course.course_length_m;
            group.mean_speed_m_s += course.speed_m_s;
            promoted += usize::from(course.level_change == Some(LevelChange::Promoted));
            demoted += usize::from(course.level_change == Some(LevelChange::Demoted));
        }
        if group.episodes > 0 {
            let n = group.episodes as f32;
            for value in [
                &mut group.mean_level,
                &mut group.mean_walked_m,
                &mut group.mean_course_length_m,
                &mut group.mean_speed_m_s,
            ] {
                *value /= n;
            }
            for ((_, fraction), count) in group.end_fractions.iter_mut().zip(ends) {
                *fraction = count as f32 / n;
            }
            group.promoted_fraction = promoted as f32 / n;
            group.demoted_fraction = demoted as f32 / n;
        }
        group
    }
}

/// The report: per kind, per traversal, all together, and the levels at the end.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MixReport {
    /// Environments run.
    pub robots: usize,
    /// Simulated time (s).
    pub duration_s: f32,
    /// With domain randomization and pushes.
    pub domain_randomization: bool,
    /// One group per terrain kind of the mix.
    pub kinds: Vec<EpisodeGroup>,
    /// One group per traversal.
    pub traversals: Vec<EpisodeGroup>,
    /// Every episode.
    pub all: EpisodeGroup,
    /// Mean curriculum level per kind when the run stopped.
    pub final_mean_levels: Vec<(&'static str, f32)>,
}

/// Runs `networks` on the crawl mix of `config` for `options.duration_s`; `progress` is
/// called with (policy steps done, total) once per simulated second.
///
/// # Errors
/// [`EvalError::Empty`] when there are no robots or `config` is not a crawl-mix run;
/// [`EvalError`] when the environments fail or the policy returns non-finite actions.
pub fn run_mix_report(
    networks: &PolicyNetworks,
    config: &RunConfig,
    robot: &RobotDescription,
    options: &MixOptions,
    mut progress: impl FnMut(usize, usize),
) -> Result<MixReport, EvalError> {
    if options.robots == 0 {
        return Err(EvalError::Empty("no robots"));
    }
    if config.sim.terrain != TerrainPreset::CrawlMix {
        return Err(EvalError::Empty(
            "the run is not a crawl-mix run (sim.terrain = \"crawl_mix\")",
        ));
    }
    let mut sim = config.sim.clone();
    sim.domain_randomization = options.domain_randomization;
    let mut env = BatchedEnv::new(options.robots, &sim, &config.reward, robot, options.seed)?;
    env.keep_finished_episodes(true);
    let mut workspace = PolicyWorkspace::new(networks, options.robots);
    let mut actions = vec![0.0f32; options.robots * NUM_JOINTS];
    let steps = (options.duration_s / POLICY_DT_S).round() as usize;
    let mut finished = Vec::new();
    let steps_per_second = (1.0 / POLICY_DT_S).round() as usize;
    for step in 1..=steps {
        act_deterministically(networks, &env, &mut workspace, &mut actions)?;
        env.step(&actions)?;
        finished.append(&mut env.take_finished_episodes());
        if step % steps_per_second == 0 || step == steps {
            progress(step, steps);
        }
    }
    let kinds = TerrainKind::CRAWL_MIX
        .iter()
        .map(|(kind, _)| {
            EpisodeGroup::of(kind.name(), finished.iter().filter(|e| e.terrain == *kind))
        })
        .collect();
    let traversals = Traversal::ALL
        .iter()
        .map(|traversal| {
            EpisodeGroup::of(
                traversal.name(),
                finished
                    .iter()
                    .filter(|e| e.course.is_some_and(|c| c.traversal == *traversal)),
            )
        })
        .collect();
    let final_mean_levels = TerrainKind::CRAWL_MIX
        .iter()
        .map(|(kind, _)| {
            let levels: Vec<usize> = env
                .terrain_levels()
                .filter(|(k, _)| k == kind)
                .map(|(_, level)| level)
                .collect();
            let mean = levels.iter().sum::<usize>() as f32 / levels.len().max(1) as f32;
            (kind.name(), mean)
        })
        .collect();
    Ok(MixReport {
        robots: options.robots,
        duration_s: options.duration_s,
        domain_randomization: options.domain_randomization,
        kinds,
        traversals,
        all: EpisodeGroup::of("all", finished.iter()),
        final_mean_levels,
    })
}

impl MixReport {
    /// The report as Markdown tables.
    pub fn to_markdown(&self) -> String {
        let mut text = format!(
            "# The policy on the training mix\n\n{} robots, {:.0} s simulated, domain randomization {}; deterministic actions.\n\n",
            self.robots,
            self.duration_s,
            if self.domain_randomization { "on" } else { "off" }
        );
        let ends: Vec<&str> = EpisodeEnd::ALL.iter().map(|end| end.name()).collect();
        for (title, groups) in [
            ("terrain kind", &self.kinds),
            ("traversal", &self.traversals),
        ] {
            let _ = writeln!(
                text,
                "| {title} | episodes | mean level | walked (m) | course (m) | speed (m/s) | promoted | demoted | {} |",
                ends.join(" | ")
            );
            let _ = writeln!(
                text,
                "|---|---:|---:|---:|---:|---:|---:|---:|{}",
                "---:|".repeat(ends.len())
            );
            for group in groups.iter().chain(std::iter::once(&self.all)) {
                let fractions: Vec<String> = group
                    .end_fractions
                    .iter()
                    .map(|(_, f)| format!("{:.0} %", 100.0 * f))
                    .collect();
                let _ = writeln!(
                    text,
                    "| {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.0} % | {:.0} % | {} |",
                    group.name,
                    group.episodes,
                    group.mean_level,
                    group.mean_walked_m,
                    group.mean_course_length_m,
                    group.mean_speed_m_s,
                    100.0 * group.promoted_fraction,
                    100.0 * group.demoted_fraction,
                    fractions.join(" | ")
                );
            }
            text.push('\n');
        }
        let levels: Vec<String> = self
            .final_mean_levels
            .iter()
            .map(|(kind, level)| format!("{kind} {level:.2}"))
            .collect();
        let _ = writeln!(
            text,
            "Mean level per kind at the end: {}.",
            levels.join(", ")
        );
        text
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::offline::eval::tests::small_policy;

    fn crawl_config() -> RunConfig {
        let mut config = RunConfig::default();
        config.sim.terrain = TerrainPreset::CrawlMix;
        config
    }

    #[test]
    fn every_ended_episode_is_counted_once_by_kind_and_by_traversal() {
        let options = MixOptions {
            robots: 14,
            duration_s: 1.0,
            seed: 3,
            domain_randomization: false,
        };
        let mut config = crawl_config();
        // Short episodes so that every robot ends a few within the second.
        config.sim.episode_length_s = 0.3;
        let mut calls = Vec::new();
        let report = run_mix_report(
            &small_policy(),
            &config,
            &RobotDescription::go2(),
            &options,
            |done, total| calls.push((done, total)),
        )
        .expect("runs");
        // Once per simulated second, the last call at the end.
        assert_eq!(calls, [(50, 50)]);
        assert_eq!(report.kinds.len(), TerrainKind::CRAWL_MIX.len());
        let by_kind: usize = report.kinds.iter().map(|g| g.episodes).sum();
        let by_traversal: usize = report.traversals.iter().map(|g| g.episodes).sum();
        assert!(report.all.episodes >= 14 * 3, "{}", report.all.episodes);
        assert_eq!(by_kind, report.all.episodes);
        assert_eq!(by_traversal, report.all.episodes);
        for group in report.kinds.iter().chain(&report.traversals) {
            let total: f32 = group.end_fractions.iter().map(|(_, f)| f).sum();
            if group.episodes > 0 {
                assert!((total - 1.0).abs() < 1e-4, "{group:?}");
                assert!(group.promoted_fraction + group.demoted_fraction <= 1.0 + 1e-6);
                assert!(group.mean_course_length_m > 1.0, "{group:?}");
            }
        }
        let markdown = report.to_markdown();
        assert!(markdown.contains("| flat_tunnel |"), "{markdown}");
        assert!(markdown.contains("| left_side_first |"), "{markdown}");
        // The same seed gives the same report.
        let again = run_mix_report(
            &small_policy(),
            &config,
            &RobotDescription::go2(),
            &options,
            |_, _| {},
        )
        .expect("runs");
        assert_eq!(again, report);
    }

    #[test]
    fn a_flat_run_or_no_robots_is_refused() {
        let flat = RunConfig::default();
        let error = run_mix_report(
            &small_policy(),
            &flat,
            &RobotDescription::go2(),
            &MixOptions::default(),
            |_, _| {},
        )
        .expect_err("flat");
        assert!(error.to_string().contains("crawl_mix"), "{error}");
        let none = MixOptions {
            robots: 0,
            ..MixOptions::default()
        };
        assert!(run_mix_report(
            &small_policy(),
            &crawl_config(),
            &RobotDescription::go2(),
            &none,
            |_, _| {}
        )
        .is_err());
    }
}
