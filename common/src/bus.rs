//! Opening a Zenoh session from the `[bus]` config: the one piece of bus I/O the roles share
//! (behind the `bus` feature, so `common` stays I/O-free for users who only need the types).

use crate::config::BusConfig;
use zenoh::{Session, Wait};

/// Errors of the bus itself (opening the session, declaring entities, publishing).
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// Zenoh refused something; the message says what.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// A thread the link needs could not be started; the message says which.
    #[error("cannot start a thread for {0}")]
    Thread(String),
}

/// Wraps any Zenoh error.
pub fn zenoh_error(error: impl std::fmt::Display) -> LinkError {
    LinkError::Zenoh(error.to_string())
}

/// A free TCP port on loopback (bound, read, released): for a listener started next, such as
/// a local learner's endpoint or a test's.
///
/// # Errors
/// When no socket can be bound on 127.0.0.1.
pub fn free_loopback_port() -> std::io::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// Opens a Zenoh session as `bus` describes, adding `extra_connect` endpoints (local mode
/// points workers at the learner this way).
///
/// # Errors
/// [`LinkError::Zenoh`] when the configuration is invalid or the session cannot open.
pub fn open_session(bus: &BusConfig, extra_connect: &[String]) -> Result<Session, LinkError> {
    let config = if bus.zenoh_config_file.is_empty() {
        zenoh::Config::from_json5(&bus.zenoh_config_json(extra_connect)).map_err(zenoh_error)?
    } else {
        zenoh::Config::from_file(&bus.zenoh_config_file).map_err(zenoh_error)?
    };
    zenoh::open(config).wait().map_err(zenoh_error)
}
