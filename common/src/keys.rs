//! Every Zenoh key expression of the project, built here and nowhere else (SPEC §6).
//!
//! | key expression                 | message                         | who publishes        |
//! |--------------------------------|---------------------------------|----------------------|
//! | `ppl/<run>/traj/<worker>`      | [`crate::wire::Message::Trajectory`] | each rollout worker |
//! | `ppl/<run>/weights`            | [`crate::wire::Message::Weights`] (also a queryable) | learner |
//! | `ppl/<run>/metrics`            | [`crate::wire::Message::Metrics`] | learner            |
//! | `ppl/<run>/control`            | [`crate::wire::Message::Control`] | learner            |
//! | `ppl/<run>/workers/<worker>`   | liveliness token                | each rollout worker  |
//!
//! The robot's keys ([`RobotKeys`], SPEC §7): the Go2's DDS topics as zenoh-bridge-dds maps
//! them (the topic name is the key, optionally behind the bridge's `--scope` prefix), and
//! deploy's own inputs.
//!
//! | key expression                 | payload                          | who publishes        |
//! |--------------------------------|----------------------------------|----------------------|
//! | `[<scope>/]rt/lowstate`        | `LowState_`, CDR ([`crate::unitree`]) | the Go2 (bridge) or sim-robot |
//! | `[<scope>/]rt/lowcmd`          | `LowCmd_`, CDR, Unitree CRC32    | deploy               |
//! | `ppl/deploy/<robot>/cmd_vel`   | velocity command (v_x, v_y, ω_z) | operator / teleop    |
//! | `ppl/deploy/<robot>/estop`     | any payload: latched e-stop      | operator             |
//! | `ppl/deploy/<robot>/weights`   | signed weights envelope          | learner host / ops   |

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
        Self {
            run: run.to_owned(),
        }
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
        let id = rest
            .strip_prefix("workers/")
            .or_else(|| rest.strip_prefix("traj/"))?;
        id.parse().ok()
    }
}

/// Why a robot name or scope cannot be part of a key expression.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RobotKeyError {
    /// The robot name is empty or holds something other than `[A-Za-z0-9_-]`.
    #[error("robot name `{0}` must be non-empty and of [A-Za-z0-9_-] only")]
    InvalidRobotName(String),
    /// A scope chunk (between `/`) is empty or holds something other than `[A-Za-z0-9_.-]`.
    #[error("scope `{0}` must be `/`-separated non-empty chunks of [A-Za-z0-9_.-] only")]
    InvalidScope(String),
}

/// The keys of one robot (SPEC §7, table in the module docs).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotKeys {
    robot: String,
    scope: String,
}

impl RobotKeys {
    /// Key prefix of deploy's own inputs.
    pub const DEPLOY_PREFIX: &'static str = "deploy";

    /// Keys of robot `robot` (deploy's inputs) whose DDS topics the bridge publishes behind
    /// `scope` (empty: no prefix, the bridge's default).
    ///
    /// # Errors
    /// [`RobotKeyError`] when the name or scope would bring key-expression syntax (`*`, `$`,
    /// `?`, `#`, empty chunks) into the keys.
    pub fn new(robot: &str, scope: &str) -> Result<Self, RobotKeyError> {
        let robot_ok = !robot.is_empty()
            && robot
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if !robot_ok {
            return Err(RobotKeyError::InvalidRobotName(robot.to_owned()));
        }
        let scope_ok = scope.is_empty()
            || scope.split('/').all(|chunk| {
                !chunk.is_empty()
                    && chunk
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
            });
        if !scope_ok {
            return Err(RobotKeyError::InvalidScope(scope.to_owned()));
        }
        Ok(Self {
            robot: robot.to_owned(),
            scope: scope.to_owned(),
        })
    }

    /// The robot name.
    pub fn robot(&self) -> &str {
        &self.robot
    }

    /// The bridge's scope prefix (empty for none).
    pub fn scope(&self) -> &str {
        &self.scope
    }

    fn dds_topic(&self, topic: &str) -> String {
        if self.scope.is_empty() {
            topic.to_owned()
        } else {
            format!("{}/{topic}", self.scope)
        }
    }

    /// `LowState_` from the robot: DDS topic `rt/lowstate`.
    pub fn low_state(&self) -> String {
        self.dds_topic("rt/lowstate")
    }

    /// `LowCmd_` to the robot: DDS topic `rt/lowcmd`.
    pub fn low_cmd(&self) -> String {
        self.dds_topic("rt/lowcmd")
    }

    /// Velocity commands for deploy.
    pub fn velocity_command(&self) -> String {
        format!("{ROOT}/{}/{}/cmd_vel", Self::DEPLOY_PREFIX, self.robot)
    }

    /// The e-stop input of deploy: any sample latches damping.
    pub fn emergency_stop(&self) -> String {
        format!("{ROOT}/{}/{}/estop", Self::DEPLOY_PREFIX, self.robot)
    }

    /// Signed policy weights for deploy (hot swap).
    pub fn weights(&self) -> String {
        format!("{ROOT}/{}/{}/weights", Self::DEPLOY_PREFIX, self.robot)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_keys_follow_the_bridge_and_documented_layout() {
        let keys = RobotKeys::new("go2-lab", "").expect("valid");
        assert_eq!(keys.low_state(), "rt/lowstate");
        assert_eq!(keys.low_cmd(), "rt/lowcmd");
        assert_eq!(keys.velocity_command(), "ppl/deploy/go2-lab/cmd_vel");
        assert_eq!(keys.emergency_stop(), "ppl/deploy/go2-lab/estop");
        assert_eq!(keys.weights(), "ppl/deploy/go2-lab/weights");
        let scoped = RobotKeys::new("go2", "lab/go2.a").expect("valid");
        assert_eq!(scoped.low_state(), "lab/go2.a/rt/lowstate");
        assert_eq!(scoped.low_cmd(), "lab/go2.a/rt/lowcmd");
        assert_eq!(scoped.scope(), "lab/go2.a");
        for robot in ["", "a/b", "*", "go2$", "x y"] {
            assert_eq!(
                RobotKeys::new(robot, ""),
                Err(RobotKeyError::InvalidRobotName(robot.to_owned()))
            );
        }
        for scope in ["/", "a//b", "a/", "**", "a/$*", "a?b"] {
            assert_eq!(
                RobotKeys::new("go2", scope),
                Err(RobotKeyError::InvalidScope(scope.to_owned()))
            );
        }
    }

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
