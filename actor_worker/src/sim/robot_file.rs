//! Where a run's robot description comes from: the embedded Go2, or a file named by
//! `sim.robot_file`, TOML or (by its extension) URDF. Kept apart from the two parsers so
//! that [`super::description`] and [`super::urdf`] do not import each other.

use super::description::RobotDescription;
use super::urdf::{description_from_urdf, UrdfMapping};
use super::SimError;
use common::config::SimConfig;
use std::path::Path;

impl RobotDescription {
    /// Reads a description file: TOML, or URDF when the extension is `.urdf` (mapped with
    /// [`UrdfMapping::default`], Unitree joint names).
    ///
    /// # Errors
    /// [`SimError::Io`] when the file cannot be read, else as the parsers.
    pub fn load(path: &Path) -> Result<Self, SimError> {
        let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let is_urdf = path
            .extension()
            .is_some_and(|ext| ext.eq_ignore_ascii_case("urdf"));
        if is_urdf {
            description_from_urdf(&text, &UrdfMapping::default())
        } else {
            Self::from_toml_str(&text, &path.display().to_string())
        }
    }

    /// The description a run uses: [`SimConfig::robot_file`] if set, else the embedded Go2.
    ///
    /// # Errors
    /// As [`RobotDescription::load`].
    pub fn from_config(config: &SimConfig) -> Result<Self, SimError> {
        if config.robot_file.is_empty() {
            Ok(Self::go2())
        } else {
            Self::load(Path::new(&config.robot_file))
        }
    }
}
