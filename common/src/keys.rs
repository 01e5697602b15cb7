//! Every Zenoh key expression of the project, built here and nowhere else (SPEC §6).
//!
//! | key expression                 | message                         | who publishes        |
//! |--------------------------------|---------------------------------|----------------------|
//! | `ppl/<run>/traj/<worker>`      | [`crate::wire::Message::Trajectory`] | each rollout worker |
//! | `ppl/<run>/weights`            | [`crate::wire::Message::Weights`] (also a queryable) | learner |
//! | `ppl/<run>/metrics`            | [`crate::wire::Message::Metrics`] | learner            |
//! | `ppl/<run>/control`            | [`crate::wire::Message::Control`] | learner            |
//! | `ppl/<run>/workers/<worker>`   | liveliness token                | each rollout worker  |

/// Root of the project's key space.
pub const ROOT: &str = "ppl";

/// The keys of one run. The run name is validated by the config (`[A-Za-z0-9_-]+`), so it
/// never contains key-expression syntax.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunKeys {
    run: String,
}

impl RunKeys {
    /// Keys under `ppl/<run>/`.
    pub fn new(run: &str) -> Self {
        Self { run: run.to_owned() }
    }

    /// The run name.
    pub fn run(&self) -> &str {
        &self.run
    }

    /// Where worker `worker_id` publishes its trajectory chunks.
    pub fn trajectory(&self, worker_id: u32) -> String {
        format!("{ROOT}/{}/traj/{worker_id}", self.run)
    }

    /// What the learner subscribes to: the trajectories of every worker.
    pub fn all_trajectories(&self) -> String {
        format!("{ROOT}/{}/traj/*", self.run)
    }

    /// Policy weights: the learner publishes each version here and answers queries on it
    /// with the latest, so a late joiner starts at once.
    pub fn weights(&self) -> String {
        format!("{ROOT}/{}/weights", self.run)
    }

    /// Per-iteration training metrics.
    pub fn metrics(&self) -> String {
        format!("{ROOT}/{}/metrics", self.run)
    }

    /// Run control (stop).
    pub fn control(&self) -> String {
        format!("{ROOT}/{}/control", self.run)
    }

    /// Liveliness token of worker `worker_id`.
    pub fn worker_liveliness(&self, worker_id: u32) -> String {
        format!("{ROOT}/{}/workers/{worker_id}", self.run)
    }

    /// What the learner watches: every worker's liveliness token.
    pub fn all_workers_liveliness(&self) -> String {
        format!("{ROOT}/{}/workers/*", self.run)
    }

    /// Worker id from a liveliness or trajectory key of this run, if it is one.
    pub fn worker_id_from_key(&self, key: &str) -> Option<u32> {
        let prefix = format!("{ROOT}/{}/", self.run);
        let rest = key.strip_prefix(&prefix)?;
        let id = rest.strip_prefix("workers/").or_else(|| rest.strip_prefix("traj/"))?;
        id.parse().ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_follow_the_documented_layout() {
        let keys = RunKeys::new("flat-walk");
        assert_eq!(keys.trajectory(3), "ppl/flat-walk/traj/3");
        assert_eq!(keys.all_trajectories(), "ppl/flat-walk/traj/*");
        assert_eq!(keys.weights(), "ppl/flat-walk/weights");
        assert_eq!(keys.metrics(), "ppl/flat-walk/metrics");
        assert_eq!(keys.control(), "ppl/flat-walk/control");
        assert_eq!(keys.worker_liveliness(7), "ppl/flat-walk/workers/7");
        assert_eq!(keys.worker_id_from_key("ppl/flat-walk/workers/7"), Some(7));
        assert_eq!(keys.worker_id_from_key("ppl/flat-walk/traj/12"), Some(12));
        assert_eq!(keys.worker_id_from_key("ppl/other/workers/7"), None);
        assert_eq!(keys.worker_id_from_key("ppl/flat-walk/workers/x"), None);
    }
}
