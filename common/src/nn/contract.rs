//! What running an exported policy needs besides its weights (issue 20), carried in the
//! policy file's safetensors metadata so that a robot never runs it with settings copied by
//! hand: the observation layout it was trained on, eq. 2's action scale, clip and default
//! pose, the PD gains it was trained with ([`PolicyContract`]); and where it came from
//! ([`PolicyProvenance`]: policy version, run id, a hash of the run's configuration).
//!
//! | metadata key | value |
//! |---|---|
//! | `ppl_observation_layout` | [`OBSERVATION_LAYOUT_VERSION`] |
//! | `action_scale`, `action_clip` | decimal f32 |
//! | `default_joint_pos_rad` | JSON array of 12 f32, the project's joint order |
//! | `kp_n_m_per_rad`, `kd_n_m_s_per_rad` | decimal f32 |
//! | `policy_version` | decimal u64 |
//! | `run_id` | 16 hex digits |
//! | `config_crc32` | CRC-32 (8 hex digits) of the run's resolved configuration (TOML) |
//!
//! `learner export` writes both; `deploy` compares the contract with its robot's settings
//! and refuses a policy that disagrees, naming each key with both values.

use super::weights::WeightsError;
use crate::layout::{ACTION_SCALE, NUM_JOINTS};
use std::collections::BTreeMap;

/// The observation layout a policy file (and the ONNX export) declares:
/// [`crate::layout`]'s o_p, o_H, command and estimate as of this version.
pub const OBSERVATION_LAYOUT_VERSION: &str = "ppl-go2-v1";
/// Its metadata key.
pub const OBSERVATION_LAYOUT_KEY: &str = "ppl_observation_layout";

const ACTION_SCALE_KEY: &str = "action_scale";
const ACTION_CLIP_KEY: &str = "action_clip";
const DEFAULT_POSE_KEY: &str = "default_joint_pos_rad";
const KP_KEY: &str = "kp_n_m_per_rad";
const KD_KEY: &str = "kd_n_m_s_per_rad";
const POLICY_VERSION_KEY: &str = "policy_version";
const RUN_ID_KEY: &str = "run_id";
const CONFIG_CRC32_KEY: &str = "config_crc32";

/// The settings a policy must run under (eq. 2 and the PD loop it was trained behind).
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyContract {
    /// [`OBSERVATION_LAYOUT_VERSION`] of the trainer.
    pub observation_layout: String,
    /// Joint target offset per unit action (eq. 2).
    pub action_scale: f32,
    /// Actions are clipped to ±this before they become targets.
    pub action_clip: f32,
    /// q₀ of eq. 2 (rad).
    pub default_joint_pos_rad: [f32; NUM_JOINTS],
    /// PD stiffness (N·m/rad).
    pub kp_n_m_per_rad: f32,
    /// PD damping (N·m·s/rad).
    pub kd_n_m_s_per_rad: f32,
}

/// Where a policy file came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PolicyProvenance {
    /// The learner's policy version of these weights.
    pub policy_version: u64,
    /// The run id (16 hex digits).
    pub run_id: String,
    /// CRC-32 of the run's resolved configuration (TOML), 8 hex digits.
    pub config_crc32: String,
}

fn invalid(key: &str, message: impl Into<String>) -> WeightsError {
    WeightsError::InvalidMetadata {
        key: key.to_owned(),
        message: message.into(),
    }
}

fn required<'m>(
    metadata: &'m BTreeMap<String, String>,
    key: &'static str,
) -> Result<&'m str, WeightsError> {
    metadata
        .get(key)
        .map(String::as_str)
        .ok_or(WeightsError::MissingMetadata(key))
}

fn parse_f32(metadata: &BTreeMap<String, String>, key: &'static str) -> Result<f32, WeightsError> {
    let value: f32 = required(metadata, key)?
        .parse()
        .map_err(|e: std::num::ParseFloatError| invalid(key, e.to_string()))?;
    if value.is_finite() {
        Ok(value)
    } else {
        Err(invalid(key, "not finite"))
    }
}

impl PolicyContract {
    /// The contract of a policy that runs with this build's observation layout
    /// ([`OBSERVATION_LAYOUT_VERSION`]) and eq. 2's [`ACTION_SCALE`], under the given clip,
    /// default pose and PD gains.
    pub fn with_this_layout(
        action_clip: f32,
        default_joint_pos_rad: [f32; NUM_JOINTS],
        kp_n_m_per_rad: f32,
        kd_n_m_s_per_rad: f32,
    ) -> Self {
        Self {
            observation_layout: OBSERVATION_LAYOUT_VERSION.to_owned(),
            action_scale: ACTION_SCALE,
            action_clip,
            default_joint_pos_rad,
            kp_n_m_per_rad,
            kd_n_m_s_per_rad,
        }
    }

    /// Writes the contract's keys into `metadata`.
    pub fn write_metadata(&self, metadata: &mut BTreeMap<String, String>) {
        metadata.insert(
            OBSERVATION_LAYOUT_KEY.into(),
            self.observation_layout.clone(),
        );
        metadata.insert(ACTION_SCALE_KEY.into(), self.action_scale.to_string());
        metadata.insert(ACTION_CLIP_KEY.into(), self.action_clip.to_string());
        metadata.insert(
            DEFAULT_POSE_KEY.into(),
            serde_json::to_string(&self.default_joint_pos_rad.to_vec()).unwrap_or_default(),
        );
        metadata.insert(KP_KEY.into(), self.kp_n_m_per_rad.to_string());
        metadata.insert(KD_KEY.into(), self.kd_n_m_s_per_rad.to_string());
    }

    /// The contract a file's metadata carries; `None` when it carries none (files written
    /// before the contract, the learner's weights messages).
    ///
    /// # Errors
    /// [`WeightsError::MissingMetadata`] when the file carries part of it,
    /// [`WeightsError::InvalidMetadata`] when a value does not parse or is not finite.
    pub fn from_metadata(
        metadata: &BTreeMap<String, String>,
    ) -> Result<Option<Self>, WeightsError> {
        if !metadata.contains_key(OBSERVATION_LAYOUT_KEY) {
            return Ok(None);
        }
        let pose: Vec<f32> = serde_json::from_str(required(metadata, DEFAULT_POSE_KEY)?)
            .map_err(|e| invalid(DEFAULT_POSE_KEY, e.to_string()))?;
        let default_joint_pos_rad: [f32; NUM_JOINTS] =
            pose.try_into().map_err(|pose: Vec<f32>| {
                invalid(
                    DEFAULT_POSE_KEY,
                    format!("{} values, expected {NUM_JOINTS}", pose.len()),
                )
            })?;
        if !default_joint_pos_rad.iter().all(|q| q.is_finite()) {
            return Err(invalid(DEFAULT_POSE_KEY, "not finite"));
        }
        Ok(Some(Self {
            observation_layout: required(metadata, OBSERVATION_LAYOUT_KEY)?.to_owned(),
            action_scale: parse_f32(metadata, ACTION_SCALE_KEY)?,
            action_clip: parse_f32(metadata, ACTION_CLIP_KEY)?,
            default_joint_pos_rad,
            kp_n_m_per_rad: parse_f32(metadata, KP_KEY)?,
            kd_n_m_s_per_rad: parse_f32(metadata, KD_KEY)?,
        }))
    }

    /// Every setting on which this (the policy's) contract and `robot`'s disagree, as
    /// `key: policy …, robot …` (empty when they agree). Numbers agree within 1e-6.
    pub fn disagreements(&self, robot: &PolicyContract) -> Vec<String> {
        let close = |a: f32, b: f32| (a - b).abs() <= 1e-6 * a.abs().max(b.abs()).max(1.0);
        let mut out = Vec::new();
        if self.observation_layout != robot.observation_layout {
            out.push(format!(
                "{OBSERVATION_LAYOUT_KEY}: policy {}, robot {}",
                self.observation_layout, robot.observation_layout
            ));
        }
        for (key, policy, robot) in [
            (ACTION_SCALE_KEY, self.action_scale, robot.action_scale),
            (ACTION_CLIP_KEY, self.action_clip, robot.action_clip),
            (KP_KEY, self.kp_n_m_per_rad, robot.kp_n_m_per_rad),
            (KD_KEY, self.kd_n_m_s_per_rad, robot.kd_n_m_s_per_rad),
        ] {
            if !close(policy, robot) {
                out.push(format!("{key}: policy {policy}, robot {robot}"));
            }
        }
        let pose_agrees = self
            .default_joint_pos_rad
            .iter()
            .zip(&robot.default_joint_pos_rad)
            .all(|(&a, &b)| close(a, b));
        if !pose_agrees {
            out.push(format!(
                "{DEFAULT_POSE_KEY}: policy {:?}, robot {:?}",
                self.default_joint_pos_rad, robot.default_joint_pos_rad
            ));
        }
        out
    }
}

impl PolicyProvenance {
    /// Writes the provenance keys into `metadata`.
    pub fn write_metadata(&self, metadata: &mut BTreeMap<String, String>) {
        metadata.insert(POLICY_VERSION_KEY.into(), self.policy_version.to_string());
        metadata.insert(RUN_ID_KEY.into(), self.run_id.clone());
        metadata.insert(CONFIG_CRC32_KEY.into(), self.config_crc32.clone());
    }

    /// The provenance a file's metadata carries; `None` when it carries no policy version.
    ///
    /// # Errors
    /// [`WeightsError::MissingMetadata`] or [`WeightsError::InvalidMetadata`] for a partial
    /// or unparsable provenance.
    pub fn from_metadata(
        metadata: &BTreeMap<String, String>,
    ) -> Result<Option<Self>, WeightsError> {
        let Some(version) = metadata.get(POLICY_VERSION_KEY) else {
            return Ok(None);
        };
        let policy_version = version
            .parse()
            .map_err(|e: std::num::ParseIntError| invalid(POLICY_VERSION_KEY, e.to_string()))?;
        Ok(Some(Self {
            policy_version,
            run_id: required(metadata, RUN_ID_KEY)?.to_owned(),
            config_crc32: required(metadata, CONFIG_CRC32_KEY)?.to_owned(),
        }))
    }

    /// The CRC-32 of a configuration's text, as [`PolicyProvenance::config_crc32`] holds it.
    pub fn config_checksum(config_toml: &str) -> String {
        format!("{:08x}", crc32fast::hash(config_toml.as_bytes()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn go2_contract() -> PolicyContract {
        PolicyContract::with_this_layout(
            100.0,
            crate::robot::JointContract::go2().default_joint_pos_rad,
            20.0,
            0.5,
        )
    }

    #[test]
    fn contract_and_provenance_round_trip_through_metadata() {
        let contract = go2_contract();
        let provenance = PolicyProvenance {
            policy_version: 451,
            run_id: "00000000000000ab".to_owned(),
            config_crc32: PolicyProvenance::config_checksum("[run]\nname = \"x\"\n"),
        };
        let mut metadata = BTreeMap::new();
        assert_eq!(PolicyContract::from_metadata(&metadata), Ok(None));
        assert_eq!(PolicyProvenance::from_metadata(&metadata), Ok(None));
        contract.write_metadata(&mut metadata);
        provenance.write_metadata(&mut metadata);
        assert_eq!(
            PolicyContract::from_metadata(&metadata),
            Ok(Some(contract.clone()))
        );
        assert_eq!(
            PolicyProvenance::from_metadata(&metadata),
            Ok(Some(provenance))
        );
        assert!(contract.disagreements(&contract).is_empty());
    }

    #[test]
    fn each_disagreement_is_named_with_both_values() {
        let policy = go2_contract();
        let robot = PolicyContract {
            kp_n_m_per_rad: 25.0,
            default_joint_pos_rad: [0.0; NUM_JOINTS],
            ..policy.clone()
        };
        let found = policy.disagreements(&robot);
        assert_eq!(found.len(), 2, "{found:?}");
        assert_eq!(found[0], "kp_n_m_per_rad: policy 20, robot 25");
        assert!(
            found[1].starts_with("default_joint_pos_rad: policy [-0.1"),
            "{found:?}"
        );
    }

    #[test]
    fn a_partial_or_broken_contract_is_an_error_not_a_default() {
        let mut metadata = BTreeMap::new();
        go2_contract().write_metadata(&mut metadata);
        let mut partial = metadata.clone();
        partial.remove(KP_KEY);
        assert_eq!(
            PolicyContract::from_metadata(&partial),
            Err(WeightsError::MissingMetadata(KP_KEY))
        );
        let mut broken = metadata.clone();
        broken.insert(DEFAULT_POSE_KEY.into(), "[0.1, 0.2]".into());
        assert!(matches!(
            PolicyContract::from_metadata(&broken),
            Err(WeightsError::InvalidMetadata { .. })
        ));
        let mut nan = metadata;
        nan.insert(KD_KEY.into(), "NaN".into());
        assert!(PolicyContract::from_metadata(&nan).is_err());
    }
}
