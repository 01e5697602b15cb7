//! An embedded Zenoh router: a session opened in router mode runs the same routing code as
//! `zenohd` (SPEC §6), so a cluster needs nothing but this binary.

use common::bus::{zenoh_error, LinkError};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use zenoh::Wait;

/// Zenoh configuration of a router listening on `listen`, multicast scouting off.
pub fn router_config_json(listen: &str) -> String {
    serde_json::json!({
        "mode": "router",
        "listen": { "endpoints": [listen] },
        "scouting": { "multicast": { "enabled": false } },
    })
    .to_string()
}

/// Opens a router session on `listen` and returns it; it routes until dropped.
///
/// # Errors
/// [`LinkError::Zenoh`] when the endpoint is invalid or taken.
pub fn open_router(listen: &str) -> Result<zenoh::Session, LinkError> {
    let config = zenoh::Config::from_json5(&router_config_json(listen)).map_err(zenoh_error)?;
    zenoh::open(config).wait().map_err(zenoh_error)
}

/// Runs a router on `listen` until Ctrl-C.
///
/// # Errors
/// As [`open_router`], or when the Ctrl-C handler cannot be installed.
pub fn run(listen: &str) -> anyhow::Result<()> {
    let session = open_router(listen)?;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))?;
    tracing::info!(listen, zid = %session.zid(), "router running; Ctrl-C stops it");
    while !stop.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(())
}
