//! What the PPL-rs command lines share (feature `cli`): the run-config arguments
//! (`--config FILE --set section.key=value`), a progress display for long commands, the log
//! setup, and the plots' font. The role crates' binaries parse their own subcommands.

use crate::config::{ConfigError, RunConfig};
use clap::Args;
use std::path::PathBuf;

/// The run's configuration: a file plus single-key overrides.
#[derive(Debug, Clone, Args)]
pub struct ConfigArgs {
    /// Run configuration (TOML); defaults to the shipped `config/default.toml`.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one key, `section.key=value` (repeatable), e.g. `--set ppo.learning_rate=3e-4`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

impl ConfigArgs {
    /// Loads the file (or the defaults) and applies the overrides.
    ///
    /// # Errors
    /// When the file cannot be read or parsed, or an override names an unknown key.
    pub fn resolve(&self) -> Result<RunConfig, ConfigError> {
        let mut config = match &self.config {
            Some(path) => RunConfig::load(path)?,
            None => RunConfig::default(),
        };
        for assignment in &self.overrides {
            config.apply_override(assignment)?;
        }
        Ok(config)
    }
}

/// Progress of a long command on stderr: a bar with the elapsed time and an estimate of the
/// time left on a terminal; one line per step otherwise (logs, CI), so that nothing is lost
/// in a file.
#[derive(Debug)]
pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    what: String,
    total: u64,
    started: std::time::Instant,
    lines: bool,
}

impl Progress {
    /// Progress over `total` steps of `what` (e.g. "eval: cells×seeds").
    pub fn new(what: &str, total: u64) -> Self {
        Self::with_lines(what, total, true)
    }

    /// As [`Progress::new`], but without a terminal it prints nothing of its own (for
    /// commands that already print a line per step, such as training).
    pub fn terminal_only(what: &str, total: u64) -> Self {
        Self::with_lines(what, total, false)
    }

    fn with_lines(what: &str, total: u64, lines: bool) -> Self {
        use std::io::IsTerminal;
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = indicatif::ProgressBar::new(total);
            if let Ok(style) = indicatif::ProgressStyle::with_template(
                "{msg} [{bar:30}] {pos}/{len}, {elapsed} elapsed, ≈ {eta} left",
            ) {
                bar.set_style(style.progress_chars("=> "));
            }
            bar.set_message(what.to_owned());
            bar
        });
        Self {
            bar,
            what: what.to_owned(),
            total,
            started: std::time::Instant::now(),
            lines,
        }
    }

    /// `done` of the total steps are done.
    pub fn set(&self, done: u64) {
        match &self.bar {
            Some(bar) => bar.set_position(done),
            None if !self.lines => {}
            None => {
                let elapsed_s = self.started.elapsed().as_secs_f64();
                let left_s =
                    elapsed_s / done.max(1) as f64 * self.total.saturating_sub(done) as f64;
                eprintln!(
                    "{}: {done}/{}, {elapsed_s:.0} s elapsed, ≈ {left_s:.0} s left",
                    self.what, self.total
                );
            }
        }
    }

    /// Prints `line` on stdout above the bar.
    pub fn println(&self, line: &str) {
        match &self.bar {
            Some(bar) => bar.println(line),
            None => println!("{line}"),
        }
    }

    /// Removes the bar.
    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

#[cfg(feature = "plot")]
/// The plots' font ([`crate::plot::find_font`]), with a warning when there is none.
pub fn plot_font() -> Option<crate::plot::FontVec> {
    let font = crate::plot::find_font();
    if font.is_none() {
        tracing::warn!(
            "no TrueType font found (set PPL_PLOT_FONT to a .ttf file): plots have no labels"
        );
    }
    font
}

/// Logs to stderr, `RUST_LOG` filtering (default `info`, Zenoh at `warn`).
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_target(false)
        .try_init();
}
