//! The run's terrain curriculum as the learner sees it: the sum of each worker's latest
//! level counts ([`CurriculumLevels`], sent with every chunk). It goes into the run
//! checkpoint and into the metadata of every weights message, so that workers joining the
//! run — after `--resume`, or a worker restarted after a crash — start where the run is
//! instead of at level 0 (the levels themselves evolve in the workers, SPEC §2).

use common::wire::CurriculumLevels;
use std::collections::BTreeMap;

/// A worker not heard from for this many iterations no longer counts (it died or left).
pub const STALE_AFTER_ITERATIONS: u64 = 20;

/// The curriculum of the run: the workers' latest counts, or the checkpoint's until they
/// arrive.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunCurriculum {
    /// What the checkpoint held (empty on a fresh run).
    restored: CurriculumLevels,
    /// Per worker: the iteration of its latest counts, and the counts.
    latest: BTreeMap<u32, (u64, CurriculumLevels)>,
}

impl RunCurriculum {
    /// Starts from `restored` (a checkpoint's curriculum).
    pub fn restored(restored: CurriculumLevels) -> Self {
        Self {
            restored,
            latest: BTreeMap::new(),
        }
    }

    /// Records worker `worker_id`'s counts, received at `iteration`. Empty counts (flat
    /// ground) are not recorded.
    pub fn observe(&mut self, worker_id: u32, iteration: u64, levels: &CurriculumLevels) {
        if !levels.is_empty() {
            self.latest.insert(worker_id, (iteration, levels.clone()));
        }
    }

    /// The run's curriculum at `iteration`: the sum of the counts of every worker heard from
    /// in the last [`STALE_AFTER_ITERATIONS`] iterations; the restored one while none is.
    pub fn current(&mut self, iteration: u64) -> CurriculumLevels {
        self.latest
            .retain(|_, (heard, _)| heard.saturating_add(STALE_AFTER_ITERATIONS) >= iteration);
        if self.latest.is_empty() {
            return self.restored.clone();
        }
        let mut sum = CurriculumLevels::default();
        for (_, levels) in self.latest.values() {
            sum.merge(levels);
        }
        sum
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn levels(kind: &str, at: &[usize]) -> CurriculumLevels {
        let mut levels = CurriculumLevels::default();
        for &level in at {
            levels.add(kind, level);
        }
        levels
    }

    #[test]
    fn the_restored_curriculum_holds_until_workers_report() {
        let restored = levels("flat_tunnel", &[2, 3]);
        let mut run = RunCurriculum::restored(restored.clone());
        assert_eq!(run.current(10), restored);
        // Flat-ground workers report nothing: still the restored one.
        run.observe(1, 10, &CurriculumLevels::default());
        assert_eq!(run.current(10), restored);
        run.observe(1, 11, &levels("flat_tunnel", &[4]));
        assert_eq!(run.current(11), levels("flat_tunnel", &[4]));
    }

    #[test]
    fn the_latest_counts_of_each_worker_are_summed_and_the_silent_drop_out() {
        let mut run = RunCurriculum::default();
        run.observe(1, 1, &levels("stairs_up", &[0, 0]));
        run.observe(2, 1, &levels("stairs_up", &[1]));
        // Worker 1's newer counts replace its older ones.
        run.observe(1, 2, &levels("stairs_up", &[2, 2]));
        assert_eq!(run.current(2).env_counts["stairs_up"], vec![0, 1, 2]);
        // Worker 2 falls silent; after the stale bound only worker 1 counts.
        let last_heard_2 = 1;
        run.observe(
            1,
            last_heard_2 + STALE_AFTER_ITERATIONS,
            &levels("stairs_up", &[3]),
        );
        let now = run.current(last_heard_2 + STALE_AFTER_ITERATIONS);
        assert_eq!(now.env_counts["stairs_up"], vec![0, 1, 0, 1]);
        let later = run.current(last_heard_2 + STALE_AFTER_ITERATIONS + 1);
        assert_eq!(later.env_counts["stairs_up"], vec![0, 0, 0, 1]);
    }
}
