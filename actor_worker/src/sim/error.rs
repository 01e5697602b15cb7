//! Errors of the simulator layer.

/// Why a robot description or a world could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A description file could not be read.
    #[error("cannot read robot file {path}: {source}")]
    Io {
        /// The file that was asked for.
        path: String,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A TOML description did not parse or did not fit the typed description (the parser's
    /// message names the key).
    #[error("invalid robot description{origin}: {message}")]
    InvalidToml {
        /// Where the text came from (` in <path>`, or empty).
        origin: String,
        /// The parser's message.
        message: String,
    },
    /// A URDF document is not well-formed XML.
    #[error("invalid URDF XML: {0}")]
    InvalidXml(String),
    /// A URDF document is well-formed but does not describe a quadruped this loader can map.
    #[error("URDF: {0}")]
    Urdf(String),
    /// A description parsed but is not physically meaningful (names the offending item).
    #[error("robot description: {0}")]
    InvalidDescription(String),
    /// A terrain collider could not be built (names the reason).
    #[error("terrain collider {index}: {reason}")]
    InvalidTerrain {
        /// Index in the terrain list.
        index: usize,
        /// What is wrong with it.
        reason: String,
    },
}
