//! An embedded Zenoh router: a session opened in router mode runs the same routing code as
//! `zenohd` (SPEC §6), so a cluster needs nothing but this binary.

use common::bus::{zenoh_error, LinkError};
use std::path::{Path, PathBuf};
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

/// Opens a router session configured by a Zenoh JSON5 file: TLS with mutual authentication,
/// access control (`ops/router-tls.json5`, `ops/README.md`). The file must say
/// `mode: "router"`, so a client's config passed by mistake is refused rather than run.
///
/// # Errors
/// [`LinkError::Zenoh`] when the file cannot be read or parsed, is not a router's, or the
/// session cannot open (a certificate file missing, an endpoint taken).
pub fn open_router_from_file(path: &Path) -> Result<zenoh::Session, LinkError> {
    let config = zenoh::Config::from_file(path)
        .map_err(|error| LinkError::Zenoh(format!("router config {}: {error}", path.display())))?;
    let mode = config.get_json("mode").map_err(zenoh_error)?;
    if mode.trim_matches('"') != "router" {
        return Err(LinkError::Zenoh(format!(
            "router config {}: mode is {mode}, a router needs mode: \"router\"",
            path.display()
        )));
    }
    zenoh::open(config).wait().map_err(zenoh_error)
}

/// Where a router's configuration comes from.
#[derive(Debug, Clone)]
pub enum RouterConfig {
    /// Plain TCP on one endpoint, multicast scouting off ([`router_config_json`]).
    Listen(String),
    /// A Zenoh JSON5 file ([`open_router_from_file`]).
    File(PathBuf),
}

/// Runs a router until Ctrl-C or SIGTERM.
///
/// # Errors
/// As [`open_router`] and [`open_router_from_file`], or when the signal handler cannot be
/// installed.
pub fn run(config: &RouterConfig) -> anyhow::Result<()> {
    let session = match config {
        RouterConfig::Listen(listen) => open_router(listen)?,
        RouterConfig::File(path) => open_router_from_file(path)?,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))?;
    tracing::info!(?config, zid = %session.zid(), "router running; Ctrl-C stops it");
    while !stop.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn error_of(text: &str) -> String {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("router.json5");
        std::fs::write(&path, text).expect("write config");
        match open_router_from_file(&path) {
            Ok(_) => panic!("{text} opened a router"),
            Err(error) => error.to_string(),
        }
    }

    #[test]
    fn a_file_that_is_not_a_routers_config_is_refused_with_its_name() {
        let client = error_of(r#"{ mode: "client", connect: { endpoints: [] } }"#);
        assert!(
            client.contains("router.json5") && client.contains("mode is \"client\""),
            "{client}"
        );
        let broken = error_of("{ mode: ");
        assert!(broken.contains("router.json5"), "{broken}");
        let Err(missing) = open_router_from_file(Path::new("/nonexistent/router.json5")) else {
            panic!("a missing file opened a router");
        };
        let missing = missing.to_string();
        assert!(missing.contains("/nonexistent/router.json5"), "{missing}");
    }

    #[test]
    fn the_shipped_tls_router_config_parses_as_a_router_with_access_control() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../ops/router-tls.json5");
        let config = zenoh::Config::from_file(&path).expect("ops/router-tls.json5 parses");
        assert_eq!(config.get_json("mode").expect("mode"), "\"router\"");
        let acl = config
            .get_json("access_control/enabled")
            .expect("access control");
        assert_eq!(acl, "true");
        let default = config
            .get_json("access_control/default_permission")
            .expect("default permission");
        assert_eq!(default, "\"deny\"");
    }
}
