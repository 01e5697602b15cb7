//! The run configuration: one TOML file per run, typed sections per role.
//!
//! Every section is a serde struct with `deny_unknown_fields`, so a misspelt key is an error
//! that names the key; every field has a documented default, and the commented file
//! `config/default.toml` at the workspace root is tested to equal [`RunConfig::default`].
//! Single keys can be overridden from the command line as `section.key=value` (TOML syntax
//! for the value), see [`RunConfig::apply_override`].

mod bus;
mod network;
mod ppo;
mod reward;
mod sim;

pub use bus::{BusConfig, BusMode, MAX_CHECKPOINT_GENERATIONS};
pub use network::{NetworkConfig, TerrainEncoder};
pub use ppo::{F32Kernels, FeatureEncoderTraining, MirrorLossSamples, PpoConfig, Precision};
pub use reward::RewardConfig;
pub use sim::{ActuatorModel, PrivilegedView, SimConfig, TerrainPreset, MAX_CURRICULUM_LEVELS};

use serde::{Deserialize, Serialize};
use std::path::Path;

/// The default configuration file, shipped in the repository and embedded in the binaries.
pub const DEFAULT_CONFIG_TOML: &str = include_str!("../../../config/default.toml");

/// Errors from reading or overriding a configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Io {
        /// The file that was asked for.
        path: String,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The TOML did not parse or did not fit the typed sections (unknown key, wrong type).
    #[error("invalid config{origin}: {message}")]
    Invalid {
        /// Where the text came from (` in <path>`, or empty).
        origin: String,
        /// The parser's message, which names the offending key.
        message: String,
    },
    /// A command-line override was not of the form `section.key=value`.
    #[error("override `{0}` is not of the form section.key=value")]
    MalformedOverride(String),
    /// A command-line override names a key that does not exist.
    #[error("unknown config key `{0}`")]
    UnknownKey(String),
    /// A value is out of its documented range.
    #[error("config key `{key}`: {reason}")]
    OutOfRange {
        /// The dotted key.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// Run identity and bookkeeping.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    /// Run name: the Zenoh key prefix `ppl/<name>/…` and the output folder `runs/<name>/`.
    /// Default `"local"`.
    pub name: String,
    /// Master seed; workers derive theirs from it and their worker index. Default 1.
    pub seed: u64,
    /// Folder under which `runs/<name>/` is created. Default `"runs"`.
    pub output_dir: String,
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            name: "local".to_owned(),
            seed: 1,
            output_dir: "runs".to_owned(),
        }
    }
}

/// Everything one training run is configured by.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Run identity.
    pub run: RunSection,
    /// Simulation, terrain and environment settings (rollout workers).
    pub sim: SimConfig,
    /// Reward weights and parameters (rollout workers), Table I and eq. 8–10.
    pub reward: RewardConfig,
    /// Network sizes (all roles), SPEC §4.
    pub network: NetworkConfig,
    /// PPO and estimator-loss hyperparameters (learner), SPEC §4.
    pub ppo: PpoConfig,
    /// The Zenoh bus and the distributed-training settings, SPEC §6.
    pub bus: BusConfig,
}

impl RunConfig {
    /// Parses a TOML document; `origin` names it in errors (a path, or empty).
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] on a syntax error, an unknown key or a wrong type; the message
    /// names the key.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let config: Self = toml::from_str(text).map_err(|e| ConfigError::Invalid {
            origin: if origin.is_empty() {
                String::new()
            } else {
                format!(" in {origin}")
            },
            message: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Reads and parses a TOML file.
    ///
    /// # Errors
    /// [`ConfigError::Io`] when the file cannot be read, else as [`RunConfig::from_toml_str`].
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Serialises to TOML (used to record the resolved config of a run beside its outputs).
    ///
    /// # Errors
    /// Never for the types here; the error type is TOML's.
    pub fn to_toml_string(&self) -> Result<String, toml::ser::Error> {
        toml::to_string_pretty(self)
    }

    /// Applies one `section.key=value` override (the value in TOML syntax; a bare word is
    /// taken as a string). Only keys that exist may be set.
    ///
    /// # Errors
    /// [`ConfigError::MalformedOverride`], [`ConfigError::UnknownKey`], or
    /// [`ConfigError::Invalid`] when the value has the wrong type.
    pub fn apply_override(&mut self, assignment: &str) -> Result<(), ConfigError> {
        let (key, raw_value) = assignment
            .split_once('=')
            .ok_or_else(|| ConfigError::MalformedOverride(assignment.to_owned()))?;
        let key = key.trim();
        let raw_value = raw_value.trim();
        if key.is_empty() {
            return Err(ConfigError::MalformedOverride(assignment.to_owned()));
        }
        let value = parse_override_value(raw_value);
        let mut tree = toml::Value::try_from(&*self).map_err(|e| ConfigError::Invalid {
            origin: String::new(),
            message: e.to_string(),
        })?;
        let (parents, leaf) = match key.rsplit_once('.') {
            Some((parents, leaf)) => (Some(parents), leaf),
            None => (None, key),
        };
        let mut node = &mut tree;
        for part in parents.into_iter().flat_map(|parents| parents.split('.')) {
            node = node
                .as_table_mut()
                .and_then(|table| table.get_mut(part))
                .ok_or_else(|| ConfigError::UnknownKey(key.to_owned()))?;
        }
        let table = node
            .as_table_mut()
            .ok_or_else(|| ConfigError::UnknownKey(key.to_owned()))?;
        // An optional key that is unset is absent from the tree: insert it, and let the typed
        // parse below decide whether such a key exists.
        let inserted = !table.contains_key(leaf);
        let slot = table.entry(leaf).or_insert(toml::Value::Boolean(false));
        if slot.is_table() {
            return Err(ConfigError::UnknownKey(key.to_owned()));
        }
        *slot = value;
        let updated: Self = tree.try_into().map_err(|e: toml::de::Error| {
            if inserted && e.message().starts_with("unknown field") {
                ConfigError::UnknownKey(key.to_owned())
            } else {
                ConfigError::Invalid {
                    origin: format!(" in override `{assignment}`"),
                    message: e.to_string(),
                }
            }
        })?;
        updated.validate()?;
        *self = updated;
        Ok(())
    }

    /// Checks ranges that types alone cannot express.
    ///
    /// # Errors
    /// [`ConfigError::OutOfRange`] naming the first offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key: &str, reason: &str| {
            Err(ConfigError::OutOfRange {
                key: key.to_owned(),
                reason: reason.to_owned(),
            })
        };
        if self.run.name.is_empty()
            || !self
                .run
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return bad("run.name", "must be non-empty and use only A-Z a-z 0-9 - _");
        }
        self.sim.validate()?;
        self.network.validate()?;
        if self.network.terrain_encoder == TerrainEncoder::PointNet
            && self.sim.privileged_view != PrivilegedView::CartesianPointCloud
        {
            return Err(ConfigError::OutOfRange {
                key: "network.terrain_encoder".into(),
                reason: format!(
                    "\"point_net\" pools over points (x, y, z) and takes \
                     sim.privileged_view = \"cartesian_point_cloud\", not \"{}\"",
                    self.sim.privileged_view.name()
                ),
            });
        }
        if self.network.terrain_encoder == TerrainEncoder::Cnn
            && self.sim.privileged_view != PrivilegedView::DepthImages
        {
            return Err(ConfigError::OutOfRange {
                key: "network.terrain_encoder".into(),
                reason: format!(
                    "\"cnn\" convolves depth images and takes \
                     sim.privileged_view = \"depth_images\", not \"{}\"",
                    self.sim.privileged_view.name()
                ),
            });
        }
        if self.network.terrain_encoder == TerrainEncoder::Cnn
            && !crate::nn::cnn_fits(&self.network, crate::layout::DEPTH_HALF_DIM)
        {
            return Err(ConfigError::OutOfRange {
                key: "network.cnn_channels".into(),
                reason: format!(
                    "{} convolutions of 3 × 3 at strides {:?} do not fit the depth view's \
                     {} × {} half images",
                    self.network.cnn_channels.len(),
                    self.network.cnn_strides,
                    crate::layout::DEPTH_HALF_ROWS,
                    crate::layout::DEPTH_IMAGE_SIDE
                ),
            });
        }
        if self.sim.privileged_view != PrivilegedView::PolarPointCloud {
            // Without scans the learner reads "nothing within range" in the polar layout;
            // another view has no such reading, and its encoders would train blind.
            if !self.sim.takes_scans() {
                return bad(
                    "sim.privileged_view",
                    "cartesian_point_cloud, elevation_map and depth_images need the scans \
                     taken (sim.terrain = \"crawl_mix\" or sim.scans = true)",
                );
            }
            // The batch's mirror image permutes the polar scan; no other view's is written.
            if self.ppo.symmetry_augmentation {
                return bad(
                    "ppo.symmetry_augmentation",
                    "the mirror image of the batch is written for sim.privileged_view = \
                     \"polar_point_cloud\" only; turn it off for cartesian_point_cloud, \
                     elevation_map and depth_images",
                );
            }
        }
        if self.network.mirror_canonicalization {
            // The learner mirrors the scans of right-half rows; only the polar view's mirror
            // is written.
            if self.sim.privileged_view != PrivilegedView::PolarPointCloud {
                return bad(
                    "network.mirror_canonicalization",
                    "the canonicalized batch mirrors the polar point cloud; it is written for \
                     sim.privileged_view = \"polar_point_cloud\" only",
                );
            }
            // A canonicalized policy is symmetric by construction: the mirror image of its
            // batch holds states it never sees, and the mirror loss is zero.
            if self.ppo.symmetry_augmentation || self.ppo.mirror_loss_coef != 0.0 {
                return bad(
                    "network.mirror_canonicalization",
                    "a canonicalized policy is symmetric by construction: turn off \
                     ppo.symmetry_augmentation and set ppo.mirror_loss_coef = 0",
                );
            }
        }
        self.reward.validate()?;
        self.ppo.validate()?;
        self.bus.validate()?;
        Ok(())
    }
}

/// TOML value of an override: a TOML literal if it parses as one, else a plain string.
fn parse_override_value(raw: &str) -> toml::Value {
    let document = format!("value = {raw}");
    match toml::from_str::<toml::Table>(&document) {
        Ok(mut table) => table
            .remove("value")
            .unwrap_or(toml::Value::String(raw.to_owned())),
        Err(_) => toml::Value::String(raw.to_owned()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_default_file_equals_default() {
        let parsed = RunConfig::from_toml_str(DEFAULT_CONFIG_TOML, "config/default.toml")
            .expect("shipped default config parses");
        assert_eq!(parsed, RunConfig::default());
    }

    #[test]
    fn shipped_crawl_preset_is_the_papers_setting() {
        let text = include_str!("../../../config/crawl.toml");
        let crawl = RunConfig::from_toml_str(text, "config/crawl.toml").expect("crawl preset");
        // The paper's widths; right side first as left side first mirrored (issue 16).
        assert!(crawl.network.same_widths(&NetworkConfig::paper()));
        assert!(crawl.network.mirror_canonicalization);
        // Table I's weights, reached through the regularization curriculum.
        assert!(crawl.reward.regularization_ramp_iterations > 0);
        let without_curriculum = RewardConfig {
            regularization_initial_scale: 1.0,
            regularization_ramp_iterations: 0,
            termination: 0.0,
            tracking_progress: 0.0,
            ..crawl.reward.clone()
        };
        assert_eq!(without_curriculum, RewardConfig::paper());
        // Falling at once must never pay (issue 16's probe): the termination penalty.
        assert_eq!(crawl.reward.termination, -200.0);
        // Standing in front of a tunnel must not pay either (issue 16's probe).
        assert_eq!(crawl.reward.tracking_progress, 2.5);
        // Each environment keeps one traversal, its level that traversal's own.
        assert!(crawl.sim.curriculum_per_traversal);
        assert_eq!(crawl.sim.terrain, TerrainPreset::CrawlMix);
        assert!(crawl.sim.domain_randomization);
        // Commands that do not pay a standing robot (issue 16's probes).
        assert_eq!(crawl.sim.course_speed_m_s, Some([0.3, 1.0]));
        // The paper's termination: flipping or falling, not trunk contact (issue 16's probe).
        assert!(!crawl.sim.terminate_on_trunk_contact);
        // L_z at the scale of the estimator's other terms (issue 16's probe).
        assert_eq!(crawl.ppo.latent_loss_coef, 20.0);
    }

    /// Each variant preset of the paper's Fig. 5 is the crawl preset with exactly what the
    /// paper changes: its run name and its privileged view (and, without a mirror of the
    /// other views, no canonicalization).
    #[test]
    fn variant_presets_are_the_crawl_preset_but_for_their_view() {
        let crawl = RunConfig::from_toml_str(
            include_str!("../../../config/crawl.toml"),
            "config/crawl.toml",
        )
        .expect("crawl preset");
        assert!(crawl.ppo.collision_estimator);
        assert_eq!(crawl.network.terrain_encoder, TerrainEncoder::Mlp);
        // (file, text, view, collision estimator, encoders): what the paper's Fig. 5 changes.
        for (file, text, view, collision_estimator, terrain_encoder) in [
            (
                "config/variants/w-o-pcs.toml",
                include_str!("../../../config/variants/w-o-pcs.toml"),
                PrivilegedView::ElevationMap,
                true,
                TerrainEncoder::Mlp,
            ),
            (
                "config/variants/w-o-pct.toml",
                include_str!("../../../config/variants/w-o-pct.toml"),
                PrivilegedView::CartesianPointCloud,
                true,
                TerrainEncoder::Mlp,
            ),
            (
                "config/variants/w-o-mlp.toml",
                include_str!("../../../config/variants/w-o-mlp.toml"),
                PrivilegedView::CartesianPointCloud,
                true,
                TerrainEncoder::PointNet,
            ),
            (
                "config/variants/w-o-ce.toml",
                include_str!("../../../config/variants/w-o-ce.toml"),
                PrivilegedView::PolarPointCloud,
                false,
                TerrainEncoder::Mlp,
            ),
            (
                "config/variants/baseline.toml",
                include_str!("../../../config/variants/baseline.toml"),
                PrivilegedView::ElevationMap,
                false,
                TerrainEncoder::Mlp,
            ),
            (
                "config/variants/dis.toml",
                include_str!("../../../config/variants/dis.toml"),
                PrivilegedView::DepthImages,
                true,
                TerrainEncoder::Cnn,
            ),
        ] {
            let variant = RunConfig::from_toml_str(text, file).expect("variant preset");
            assert_eq!(variant.sim.privileged_view, view, "{file}");
            assert_eq!(
                variant.ppo.collision_estimator, collision_estimator,
                "{file}"
            );
            assert_eq!(variant.network.terrain_encoder, terrain_encoder, "{file}");
            assert_ne!(
                variant.run.name, crawl.run.name,
                "{file}: a run name of its own"
            );
            let mut as_crawl = variant.clone();
            as_crawl.sim.privileged_view = crawl.sim.privileged_view;
            as_crawl.ppo.collision_estimator = crawl.ppo.collision_estimator;
            as_crawl.network.terrain_encoder = crawl.network.terrain_encoder;
            as_crawl.run.name = crawl.run.name.clone();
            // Canonicalization needs the polar view's mirror, which the other views lack;
            // the reduced Fig. 5A trained all seven without it (docs/fig5a-reduced).
            assert!(!variant.network.mirror_canonicalization, "{file}");
            as_crawl.network.mirror_canonicalization = crawl.network.mirror_canonicalization;
            assert_eq!(
                as_crawl, crawl,
                "{file} differs from config/crawl.toml elsewhere"
            );
        }
    }

    /// PointNet encoders pool over points; a view that has none is refused at start, and
    /// the message names both keys.
    #[test]
    fn point_net_encoders_need_the_cartesian_point_cloud() {
        let text = include_str!("../../../config/variants/w-o-mlp.toml");
        RunConfig::from_toml_str(text, "w-o-mlp.toml").expect("w/o MLP preset");
        for view in ["polar_point_cloud", "elevation_map"] {
            let changed = text.replace(
                "privileged_view = \"cartesian_point_cloud\"",
                &format!("privileged_view = \"{view}\""),
            );
            let error = RunConfig::from_toml_str(&changed, "w-o-mlp.toml")
                .expect_err("PointNet without points");
            let message = error.to_string();
            assert!(
                message.contains("network.terrain_encoder") && message.contains(view),
                "{message}"
            );
        }
    }

    /// CNN encoders convolve depth images; any other view is refused at start, naming both
    /// keys, and so are strides that do not match the channels.
    #[test]
    fn cnn_encoders_need_the_depth_images() {
        let text = include_str!("../../../config/variants/dis.toml");
        RunConfig::from_toml_str(text, "dis.toml").expect("DIS preset");
        for view in [
            "polar_point_cloud",
            "cartesian_point_cloud",
            "elevation_map",
        ] {
            let changed = text.replace(
                "privileged_view = \"depth_images\"",
                &format!("privileged_view = \"{view}\""),
            );
            let message = RunConfig::from_toml_str(&changed, "dis.toml")
                .expect_err("a CNN without images")
                .to_string();
            assert!(
                message.contains("network.terrain_encoder") && message.contains(view),
                "{message}"
            );
        }
        let deep = text
            .replace("cnn_channels = [8, 16]", "cnn_channels = [8, 16, 16]")
            .replace("cnn_strides = [1, 2]", "cnn_strides = [1, 2, 2]");
        let message = RunConfig::from_toml_str(&deep, "dis.toml")
            .expect_err("a third convolution has no room")
            .to_string();
        assert!(message.contains("network.cnn_channels"), "{message}");
        for strides in ["[1]", "[1, 0]", "[1, 9]"] {
            let changed = text.replace("cnn_strides = [1, 2]", &format!("cnn_strides = {strides}"));
            let message = RunConfig::from_toml_str(&changed, "dis.toml")
                .expect_err("strides that do not fit")
                .to_string();
            assert!(message.contains("network.cnn_strides"), "{message}");
        }
    }

    #[test]
    fn two_core_crawl_preset_is_the_crawl_preset_at_the_flat_walkers_widths() {
        let paper = RunConfig::from_toml_str(
            include_str!("../../../config/crawl.toml"),
            "config/crawl.toml",
        )
        .expect("crawl preset");
        let two_core = RunConfig::from_toml_str(
            include_str!("../../../config/crawl-two-core.toml"),
            "config/crawl-two-core.toml",
        )
        .expect("two-core crawl preset");
        // The widths of config/default.toml, which models/flat-walker has; canonicalized
        // as the paper preset.
        assert!(two_core.network.same_widths(&RunConfig::default().network));
        assert!(two_core.network.mirror_canonicalization);
        assert!(paper.network.mirror_canonicalization);
        assert_eq!(two_core.run.name, "crawl-two-core");
        let same_otherwise = RunConfig {
            network: paper.network.clone(),
            run: paper.run.clone(),
            ..two_core
        };
        assert_eq!(same_otherwise, paper);
    }

    #[test]
    fn unknown_key_is_an_error_naming_the_key() {
        let err = RunConfig::from_toml_str("[ppo]\nlearning_rat = 1e-3\n", "")
            .expect_err("misspelt key must be refused");
        assert!(err.to_string().contains("learning_rat"), "{err}");
        let err = RunConfig::from_toml_str("[nonsense]\nx = 1\n", "").expect_err("section");
        assert!(err.to_string().contains("nonsense"), "{err}");
    }

    #[test]
    fn mirror_canonicalization_is_refused_where_the_batch_has_no_mirror_or_is_mirrored_twice() {
        let crawl = "[sim]\nterrain = \"crawl_mix\"\n[network]\nmirror_canonicalization = true\n";
        let config = RunConfig::from_toml_str(crawl, "").expect("polar point cloud");
        assert!(config.network.mirror_canonicalization);
        for (extra, named) in [
            (
                "[ppo]\nsymmetry_augmentation = true\n",
                "ppo.symmetry_augmentation",
            ),
            ("[ppo]\nmirror_loss_coef = 0.1\n", "ppo.mirror_loss_coef"),
        ] {
            let message = RunConfig::from_toml_str(&format!("{crawl}{extra}"), "")
                .expect_err("mirrored twice")
                .to_string();
            assert!(message.contains(named), "{message}");
        }
        let elevation = crawl.replace(
            "[network]",
            "privileged_view = \"elevation_map\"\n[network]",
        );
        let message = RunConfig::from_toml_str(&elevation, "")
            .expect_err("no mirror of the elevation map")
            .to_string();
        assert!(
            message.contains("network.mirror_canonicalization"),
            "{message}"
        );
    }

    #[test]
    fn every_view_is_taken_with_scans_and_refused_where_it_cannot_train() {
        for view in ["elevation_map", "cartesian_point_cloud", "depth_images"] {
            let crawl = format!("[sim]\nterrain = \"crawl_mix\"\nprivileged_view = \"{view}\"\n");
            RunConfig::from_toml_str(&crawl, "").expect("taken on the crawl mix");
            // Flat ground without scans: nothing to feed its encoders.
            let flat = format!("[sim]\nprivileged_view = \"{view}\"\n");
            let message = RunConfig::from_toml_str(&flat, "")
                .expect_err("refused without scans")
                .to_string();
            assert!(message.contains("sim.privileged_view"), "{message}");
            assert!(message.contains("sim.scans"), "{message}");
            // Symmetry augmentation mirrors the polar scan only.
            let mirrored = format!("{crawl}[ppo]\nsymmetry_augmentation = true\n");
            let message = RunConfig::from_toml_str(&mirrored, "")
                .expect_err("refused with the mirror image")
                .to_string();
            assert!(message.contains("ppo.symmetry_augmentation"), "{message}");
        }
        RunConfig::from_toml_str("[sim]\nprivileged_view = \"polar_point_cloud\"\n", "")
            .expect("the polar view is taken");
    }

    #[test]
    fn wrong_type_is_an_error() {
        let err = RunConfig::from_toml_str("[run]\nseed = \"one\"\n", "").expect_err("type");
        assert!(err.to_string().contains("seed"), "{err}");
    }

    #[test]
    fn overrides_set_single_keys_and_refuse_unknown_ones() {
        let mut config = RunConfig::default();
        config.apply_override("run.seed=7").expect("seed override");
        assert_eq!(config.run.seed, 7);
        config
            .apply_override("run.name=flat-walk")
            .expect("bare string");
        assert_eq!(config.run.name, "flat-walk");
        assert!(matches!(
            config.apply_override("run.sead=7"),
            Err(ConfigError::UnknownKey(key)) if key == "run.sead"
        ));
        assert!(matches!(
            config.apply_override("run"),
            Err(ConfigError::MalformedOverride(_))
        ));
        assert!(matches!(
            config.apply_override("run=1"),
            Err(ConfigError::UnknownKey(_))
        ));
        assert!(config.apply_override("run.seed=\"x\"").is_err());
        assert_eq!(config.run.seed, 7, "a refused override changes nothing");
        assert!(matches!(
            config.apply_override("run.name=a/b"),
            Err(ConfigError::OutOfRange { .. })
        ));
    }

    #[test]
    fn curriculum_levels_are_counted_with_their_entry_levels() {
        let mut config = RunConfig::default();
        config
            .apply_override("sim.curriculum_entry_levels=3")
            .expect("entry levels");
        config
            .apply_override("sim.curriculum_initial_max_level=12")
            .expect("last level");
        assert_eq!(config.sim.total_curriculum_levels(), 13);
        assert!(matches!(
            config.apply_override("sim.curriculum_initial_max_level=13"),
            Err(ConfigError::OutOfRange { key, .. }) if key == "sim.curriculum_levels"
        ));
        assert!(config
            .apply_override("sim.curriculum_entry_levels=23")
            .is_err());
        assert_eq!(config.sim.curriculum_entry_levels, 3, "refused: unchanged");
    }

    #[test]
    fn an_unset_optional_key_can_be_set_and_a_bad_range_is_refused() {
        let mut config = RunConfig::default();
        assert_eq!(config.sim.course_speed_m_s, None);
        config
            .apply_override("sim.course_speed_m_s=[0.5, 1.0]")
            .expect("optional key");
        assert_eq!(config.sim.course_speed_m_s, Some([0.5, 1.0]));
        let text = config.to_toml_string().expect("serialises");
        let reparsed = RunConfig::from_toml_str(&text, "").expect("round trip");
        assert_eq!(reparsed, config);
        for bad in ["[1.0, 0.5]", "[0.0, 1.0]", "[0.5, nan]"] {
            assert!(matches!(
                config.apply_override(&format!("sim.course_speed_m_s={bad}")),
                Err(ConfigError::OutOfRange { key, .. }) if key == "sim.course_speed_m_s"
            ));
        }
        assert_eq!(
            config.sim.course_speed_m_s,
            Some([0.5, 1.0]),
            "refused: unchanged"
        );
        // A misspelt key is still unknown, whether or not it would be optional.
        assert!(matches!(
            config.apply_override("sim.course_sped_m_s=[0.5, 1.0]"),
            Err(ConfigError::UnknownKey(key)) if key == "sim.course_sped_m_s"
        ));
        assert!(matches!(
            config.apply_override("simm.course_speed_m_s=[0.5, 1.0]"),
            Err(ConfigError::UnknownKey(_))
        ));
    }

    #[test]
    fn learning_rate_bounds_and_loss_coefficients_are_checked_naming_the_key() {
        let mut config = RunConfig::default();
        for (assignment, key) in [
            ("ppo.min_learning_rate=0.1", "ppo.min_learning_rate"),
            ("ppo.min_learning_rate=0.0", "ppo.min_learning_rate"),
            ("ppo.max_grad_norm=-1.0", "ppo.max_grad_norm"),
            ("ppo.clip=nan", "ppo.clip"),
            ("ppo.entropy_coef=-0.01", "ppo.entropy_coef"),
            ("ppo.desired_kl=inf", "ppo.desired_kl"),
        ] {
            let error = config.apply_override(assignment).expect_err(assignment);
            assert!(
                matches!(&error, ConfigError::OutOfRange { key: k, .. } if k == key),
                "{assignment}: {error}"
            );
        }
        assert_eq!(config, RunConfig::default(), "refused: unchanged");
        config
            .apply_override("ppo.desired_kl=0.0")
            .expect("0 turns the schedule off");
    }

    #[test]
    fn traversal_shares_must_be_non_negative_weights_with_a_positive_sum() {
        let mut config = RunConfig::default();
        for shares in [
            "[0.0, 0.0, 0.0, 0.0]",
            "[1.0, -1.0, 1.0, 1.0]",
            "[1.0, nan, 1.0, 1.0]",
            "[1.0, inf, 1.0, 1.0]",
            "[3e38, 3e38, 0.0, 0.0]",
        ] {
            let assignment = format!("sim.traversal_shares={shares}");
            let error = config.apply_override(&assignment).expect_err(&assignment);
            assert!(
                matches!(&error, ConfigError::OutOfRange { key, .. } if key == "sim.traversal_shares"),
                "{assignment}: {error}"
            );
        }
        assert!(config
            .apply_override("sim.traversal_shares=[1.0, 1.0]")
            .is_err());
        assert_eq!(config, RunConfig::default(), "refused: unchanged");
        config
            .apply_override("sim.traversal_shares=[1.0, 1.0, 1.0, 2.0]")
            .expect("right side first twice the others");
        assert_eq!(config.sim.traversal_shares, [1.0, 1.0, 1.0, 2.0]);
    }

    #[test]
    fn network_widths_are_bounded_naming_the_key() {
        let mut config = RunConfig::default();
        for assignment in [
            "network.actor_hidden=[0]",
            "network.actor_hidden=[100000]",
            "network.actor_hidden=[8,8,8,8,8,8,8,8,8]",
        ] {
            assert!(
                matches!(
                    config.apply_override(assignment),
                    Err(ConfigError::OutOfRange { key, .. }) if key == "network.actor_hidden"
                ),
                "{assignment}"
            );
        }
        config
            .apply_override("network.critic_hidden=[8192]")
            .expect("the widest allowed");
    }

    #[test]
    fn missing_file_is_a_clear_error() {
        let err = RunConfig::load(Path::new("/nonexistent/ppl.toml")).expect_err("missing");
        assert!(err.to_string().contains("/nonexistent/ppl.toml"));
    }
}
