//! The Zenoh bus and distributed-training settings (SPEC §6).

use super::ConfigError;
use serde::{Deserialize, Serialize};

/// How a process joins the Zenoh network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BusMode {
    /// Peer to peer (local mode: loopback, no router).
    Peer,
    /// Client of a router (cluster mode).
    Client,
}

/// Zenoh session and actor-learner settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BusConfig {
    /// Session mode. Default `peer`.
    pub mode: BusMode,
    /// Endpoints to connect to, e.g. `tcp/10.0.0.2:7447`. Default none.
    pub connect: Vec<String>,
    /// Endpoints to listen on. Default `tcp/127.0.0.1:0` (loopback, any port).
    pub listen: Vec<String>,
    /// Multicast scouting (peer discovery on the LAN). Default false: local mode finds its
    /// peers by the learner's explicit endpoint, which also works where multicast is blocked.
    pub multicast_scouting: bool,
    /// Optional path to a full Zenoh JSON5 config that replaces the fields above (TLS,
    /// access control). Default empty.
    pub zenoh_config_file: String,
    /// Rollout worker processes started by `train --local`. Default 2: on two cores the
    /// learner's update takes about a third of the time, so two simulating processes keep
    /// both cores busy (≈ 5,500 env steps/s against ≈ 3,900 with one).
    pub local_workers: usize,
    /// Environments per worker. Default 256 (a chunk of 256 × 24 steps per update).
    pub envs_per_worker: usize,
    /// Trajectory data produced with a policy more than this many versions behind the
    /// learner is dropped and counted. Default 1.
    pub max_policy_lag: u64,
    /// Write a checkpoint every this many iterations. Default 50.
    pub checkpoint_every: u64,
    /// Checkpoints kept: `checkpoint.bin` and the generations before it, `checkpoint.1.bin`
    /// (the previous) … `checkpoint.{n−1}.bin`, so that a damaged latest one (a full disk,
    /// a bad update) leaves an older one to resume from. Default 3.
    pub checkpoint_generations: usize,
}

/// Most checkpoints a run may keep (`bus.checkpoint_generations`): also how far `--resume`
/// looks for older ones.
pub const MAX_CHECKPOINT_GENERATIONS: usize = 100;

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            mode: BusMode::Peer,
            connect: Vec::new(),
            listen: vec!["tcp/127.0.0.1:0".to_owned()],
            multicast_scouting: false,
            zenoh_config_file: String::new(),
            local_workers: 2,
            envs_per_worker: 256,
            max_policy_lag: 1,
            checkpoint_every: 50,
            checkpoint_generations: 3,
        }
    }
}

impl BusConfig {
    /// Peer mode on explicit endpoints, multicast scouting off: how processes on one host
    /// (or hosts that know each other's addresses) connect without a router.
    pub fn peer(listen: Vec<String>, connect: Vec<String>) -> Self {
        Self {
            mode: BusMode::Peer,
            listen,
            connect,
            multicast_scouting: false,
            ..Self::default()
        }
    }

    /// The Zenoh session configuration these keys describe, as JSON (which Zenoh's JSON5
    /// parser reads), with `extra_connect` endpoints appended to `connect` (local mode uses it
    /// to point workers at the learner). When `zenoh_config_file` is set, the caller loads
    /// that file instead.
    pub fn zenoh_config_json(&self, extra_connect: &[String]) -> String {
        let mode = match self.mode {
            BusMode::Peer => "peer",
            BusMode::Client => "client",
        };
        let connect: Vec<&String> = self.connect.iter().chain(extra_connect).collect();
        serde_json::json!({
            "mode": mode,
            "connect": { "endpoints": connect },
            "listen": { "endpoints": if self.mode == BusMode::Client { &[][..] } else { &self.listen[..] } },
            "scouting": {
                "multicast": { "enabled": self.multicast_scouting },
                "gossip": { "enabled": true },
            },
        })
        .to_string()
    }

    /// Range checks.
    ///
    /// # Errors
    /// [`ConfigError::OutOfRange`] naming the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.envs_per_worker == 0 {
            return Err(ConfigError::OutOfRange {
                key: "bus.envs_per_worker".to_owned(),
                reason: "must be at least 1".to_owned(),
            });
        }
        if self.checkpoint_every == 0 {
            return Err(ConfigError::OutOfRange {
                key: "bus.checkpoint_every".to_owned(),
                reason: "must be at least 1".to_owned(),
            });
        }
        if !(1..=MAX_CHECKPOINT_GENERATIONS).contains(&self.checkpoint_generations) {
            return Err(ConfigError::OutOfRange {
                key: "bus.checkpoint_generations".to_owned(),
                reason: format!("must lie in 1..={MAX_CHECKPOINT_GENERATIONS}"),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zenoh_config_carries_mode_endpoints_and_scouting() {
        let config = BusConfig::default();
        let json: serde_json::Value =
            serde_json::from_str(&config.zenoh_config_json(&["tcp/127.0.0.1:7000".to_owned()]))
                .expect("valid JSON");
        assert_eq!(json["mode"], "peer");
        assert_eq!(json["connect"]["endpoints"][0], "tcp/127.0.0.1:7000");
        assert_eq!(json["listen"]["endpoints"][0], "tcp/127.0.0.1:0");
        assert_eq!(json["scouting"]["multicast"]["enabled"], false);
        let client = BusConfig {
            mode: BusMode::Client,
            ..BusConfig::default()
        };
        let json: serde_json::Value =
            serde_json::from_str(&client.zenoh_config_json(&[])).expect("valid JSON");
        assert_eq!(json["mode"], "client");
        assert_eq!(
            json["listen"]["endpoints"].as_array().map(Vec::len),
            Some(0)
        );
    }
}
