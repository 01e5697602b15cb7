//! `learner plot runs/<name>`: PNG training plots from the run's MCAP log (issue 8 §4).
//!
//! Each figure has one row per metric and two panels per row: against the iteration and
//! against wall time (minutes). Figures: `tracking.png`, `reward.png`, `losses.png`,
//! `curriculum.png` (when the run has a terrain curriculum) and `throughput.png`.
//!
//! The drawing is [`common::plot`] (no system library). Text uses a TrueType font found on
//! the system or named by `PPL_PLOT_FONT`; without one the plots are drawn without labels and
//! a warning says so.

use crate::train_log::{read_train_log, MetricSeries, TrainLogError};
use common::plot::{line_panel, Canvas, FontVec, PngWriteError, BLACK};
use std::path::{Path, PathBuf};

/// Why plotting failed.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The training log could not be read.
    #[error(transparent)]
    Log(#[from] TrainLogError),
    /// A PNG (or its folder) could not be written.
    #[error(transparent)]
    Write(#[from] PngWriteError),
}

/// A figure: a file name and the metrics it shows, one row each.
#[derive(Debug, Clone)]
pub struct FigureSpec {
    /// File name (`tracking.png`).
    pub file_name: &'static str,
    /// Title at the top.
    pub title: &'static str,
    /// Metric names (`metrics.jsonl` keys); a trailing `*` matches a prefix.
    pub metrics: &'static [&'static str],
}

/// The figures `learner plot` draws.
pub const FIGURES: &[FigureSpec] = &[
    FigureSpec {
        file_name: "tracking.png",
        title: "linear-velocity tracking exp(-4|v_xy - v_cmd|^2)",
        metrics: &["tracking_lin_vel", "episode/tracking_lin_vel"],
    },
    FigureSpec {
        file_name: "reward.png",
        title: "reward",
        metrics: &["mean_reward", "charts/mean_return", "episode/length_steps"],
    },
    FigureSpec {
        file_name: "losses.png",
        title: "losses",
        metrics: &[
            "losses/policy_loss",
            "losses/value_loss",
            "losses/approx_kl",
            "losses/entropy",
            "estimator/velocity_mse",
            "estimator/collision_bce",
            "estimator/reconstruction_mse",
            "estimator/latent_mse",
        ],
    },
    FigureSpec {
        file_name: "curriculum.png",
        title: "terrain curriculum: mean level",
        metrics: &["curriculum/*"],
    },
    FigureSpec {
        file_name: "throughput.png",
        title: "throughput and timing",
        metrics: &[
            "charts/env_steps_per_s",
            "collect_s",
            "learn_s",
            "policy_lag",
            "charts/learning_rate",
        ],
    },
];

/// Width of a figure (px) and height of one metric row.
const WIDTH: usize = 1400;
const ROW_HEIGHT: usize = 260;
const TITLE_HEIGHT: usize = 40;

/// The metric names of `spec` present in `series`, in the spec's order.
fn figure_metrics(spec: &FigureSpec, series: &MetricSeries) -> Vec<String> {
    let mut names = Vec::new();
    for pattern in spec.metrics {
        match pattern.strip_suffix('*') {
            Some(prefix) => names.extend(
                series
                    .keys()
                    .filter(|name| name.starts_with(prefix))
                    .cloned(),
            ),
            None if series.contains_key(*pattern) => names.push((*pattern).to_owned()),
            None => {}
        }
    }
    names
}

/// Draws the figures of `series` into `out_dir`; returns the files written.
///
/// # Errors
/// [`PlotError::Write`] when a file cannot be written.
pub fn plot_series(
    series: &MetricSeries,
    out_dir: &Path,
    font: Option<&FontVec>,
) -> Result<Vec<PathBuf>, PlotError> {
    std::fs::create_dir_all(out_dir).map_err(|e| PngWriteError {
        path: out_dir.display().to_string(),
        message: e.to_string(),
    })?;
    let mut written = Vec::new();
    for spec in FIGURES {
        let metrics = figure_metrics(spec, series);
        if metrics.is_empty() {
            continue;
        }
        let height = TITLE_HEIGHT + ROW_HEIGHT * metrics.len();
        let mut canvas = Canvas::new(WIDTH, height, font);
        canvas.text(16.0, 8.0, 20.0, spec.title, BLACK);
        let half = WIDTH as f64 / 2.0;
        for (row, name) in metrics.iter().enumerate() {
            let top = (TITLE_HEIGHT + row * ROW_HEIGHT) as f64;
            let points = &series[name];
            let by_iteration: Vec<(f64, f64)> = points.iter().map(|p| (p.0, p.2)).collect();
            let by_minutes: Vec<(f64, f64)> = points.iter().map(|p| (p.1 / 60.0, p.2)).collect();
            let rect = (0.0, top, half, ROW_HEIGHT as f64);
            line_panel(&mut canvas, rect, name, "iteration", &by_iteration);
            let rect = (half, top, half, ROW_HEIGHT as f64);
            line_panel(&mut canvas, rect, name, "wall time (min)", &by_minutes);
        }
        let path = out_dir.join(spec.file_name);
        canvas.write_png(&path)?;
        written.push(path);
    }
    Ok(written)
}

/// `learner plot`: reads `<run_dir>/train.mcap` and writes the figures into `out_dir`
/// (default `<run_dir>/plots`).
///
/// # Errors
/// [`PlotError`] when the log cannot be read or a PNG cannot be written.
pub fn plot_run(run_dir: &Path, out_dir: Option<&Path>) -> Result<Vec<PathBuf>, PlotError> {
    let series = read_train_log(&run_dir.join("train.mcap"))?;
    let font = common::cli::plot_font();
    let default_out = run_dir.join("plots");
    plot_series(&series, out_dir.unwrap_or(&default_out), font.as_ref())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::IterationRecord;
    use crate::train_log::TrainLog;
    use std::collections::BTreeMap;

    #[test]
    fn a_short_runs_log_gives_non_empty_pngs_with_and_without_a_font() {
        let dir = tempfile::tempdir().expect("temp dir");
        let run_dir = dir.path();
        let mut log = TrainLog::create(&run_dir.join("train.mcap"), 0.0, None).expect("create");
        for iteration in 1..=20 {
            let i = f64::from(iteration);
            log.append(&IterationRecord {
                values: BTreeMap::from([
                    ("iteration".to_owned(), i),
                    ("wall_s".to_owned(), 5.0 * i),
                    ("tracking_lin_vel".to_owned(), 0.33 + 0.02 * i),
                    ("losses/value_loss".to_owned(), 1.0 / i),
                    ("charts/env_steps_per_s".to_owned(), 5000.0),
                    (
                        "curriculum/flat_tunnel_mean_level".to_owned(),
                        (i / 4.0).floor(),
                    ),
                    (
                        "mean_reward".to_owned(),
                        if iteration == 3 { f64::NAN } else { i },
                    ),
                ]),
            })
            .expect("append");
        }
        log.finish().expect("finish");
        let written = plot_run(run_dir, None).expect("plots");
        let names: Vec<String> = written
            .iter()
            .map(|p| p.file_name().expect("name").to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            [
                "tracking.png",
                "reward.png",
                "losses.png",
                "curriculum.png",
                "throughput.png"
            ]
        );
        for path in &written {
            let bytes = std::fs::read(path).expect("read");
            assert!(
                bytes.starts_with(b"\x89PNG\r\n\x1a\n"),
                "{}",
                path.display()
            );
            let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
            let reader = decoder.read_info().expect("a valid PNG");
            assert_eq!(reader.info().width as usize, WIDTH);
        }
        // Without a font the same figures are drawn (no labels).
        let series = read_train_log(&run_dir.join("train.mcap")).expect("read");
        let bare = plot_series(&series, &run_dir.join("bare"), None).expect("plots");
        assert_eq!(bare.len(), written.len());
        // A run without a log is a clear error naming the file.
        let error = plot_run(&run_dir.join("missing"), None).expect_err("no log");
        assert!(error.to_string().contains("train.mcap"), "{error}");
    }
}
