//! `learner plot runs/<name>`: PNG training plots from the run's MCAP log (issue 8 §4).
//!
//! Each figure has one row per metric and two panels per row: against the iteration and
//! against wall time (minutes). Figures: `tracking.png`, `reward.png`, `losses.png`,
//! `curriculum.png` (when the run has a terrain curriculum) and `throughput.png`.
//!
//! The drawing is done here (lines into an RGB buffer, PNG by the `png` crate), so no system
//! library is needed. Text uses a TrueType font found on the system (DejaVu Sans, Liberation
//! Sans, Arial …, or the file named by `PPL_PLOT_FONT`); without one the plots are drawn
//! without labels and a warning says so.

use crate::train_log::{read_train_log, MetricSeries, TrainLogError};
use ab_glyph::{Font, FontVec, PxScale, ScaleFont};
use std::path::{Path, PathBuf};

/// Why plotting failed.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The training log could not be read.
    #[error(transparent)]
    Log(#[from] TrainLogError),
    /// A PNG could not be written.
    #[error("writing {path}: {message}")]
    Write {
        /// The file.
        path: String,
        /// The cause.
        message: String,
    },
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

type Rgb = [u8; 3];
const WHITE: Rgb = [255, 255, 255];
const BLACK: Rgb = [20, 20, 20];
const GRID: Rgb = [225, 225, 225];
const LINE: Rgb = [31, 119, 180];

/// Where TrueType fonts usually are (Debian/Ubuntu, Fedora, Arch, macOS, Windows).
const FONT_CANDIDATES: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/liberation-sans/LiberationSans-Regular.ttf",
    "/System/Library/Fonts/Supplemental/Arial.ttf",
    "/Library/Fonts/Arial.ttf",
    "C:\\Windows\\Fonts\\arial.ttf",
];

/// The first usable font: `PPL_PLOT_FONT`, then the usual system locations.
pub fn find_font() -> Option<FontVec> {
    let from_env = std::env::var_os("PPL_PLOT_FONT").map(PathBuf::from);
    from_env
        .into_iter()
        .chain(FONT_CANDIDATES.iter().map(PathBuf::from))
        .find_map(|path| {
            let bytes = std::fs::read(&path).ok()?;
            FontVec::try_from_vec(bytes).ok()
        })
}

/// An RGB raster with lines and text.
struct Canvas<'f> {
    width: usize,
    height: usize,
    pixels: Vec<Rgb>,
    font: Option<&'f FontVec>,
}

impl<'f> Canvas<'f> {
    fn new(width: usize, height: usize, font: Option<&'f FontVec>) -> Self {
        Self {
            width,
            height,
            pixels: vec![WHITE; width * height],
            font,
        }
    }

    fn blend(&mut self, x: i64, y: i64, color: Rgb, alpha: f32) {
        if x < 0 || y < 0 || x as usize >= self.width || y as usize >= self.height {
            return;
        }
        let pixel = &mut self.pixels[y as usize * self.width + x as usize];
        let alpha = alpha.clamp(0.0, 1.0);
        for (p, c) in pixel.iter_mut().zip(color) {
            *p = (f32::from(*p) * (1.0 - alpha) + f32::from(c) * alpha).round() as u8;
        }
    }

    fn horizontal(&mut self, x0: i64, x1: i64, y: i64, color: Rgb) {
        for x in x0.min(x1)..=x0.max(x1) {
            self.blend(x, y, color, 1.0);
        }
    }

    fn vertical(&mut self, x: i64, y0: i64, y1: i64, color: Rgb) {
        for y in y0.min(y1)..=y0.max(y1) {
            self.blend(x, y, color, 1.0);
        }
    }

    /// A 2-px line (Bresenham, each point a 2 × 2 dot).
    fn line(&mut self, from: (f64, f64), to: (f64, f64), color: Rgb) {
        let (mut x0, mut y0) = (from.0.round() as i64, from.1.round() as i64);
        let (x1, y1) = (to.0.round() as i64, to.1.round() as i64);
        let dx = (x1 - x0).abs();
        let dy = -(y1 - y0).abs();
        let sx = if x0 < x1 { 1 } else { -1 };
        let sy = if y0 < y1 { 1 } else { -1 };
        let mut error = dx + dy;
        loop {
            for (ox, oy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                self.blend(x0 + ox, y0 + oy, color, 1.0);
            }
            if x0 == x1 && y0 == y1 {
                break;
            }
            let doubled = 2 * error;
            if doubled >= dy {
                error += dy;
                x0 += sx;
            }
            if doubled <= dx {
                error += dx;
                y0 += sy;
            }
        }
    }

    /// Text with its top-left corner at (x, y); returns its width (0 without a font).
    fn text(&mut self, x: f64, y: f64, size: f32, text: &str, color: Rgb) -> f64 {
        let Some(font) = self.font else {
            return 0.0;
        };
        let scale = PxScale::from(size);
        let scaled = font.as_scaled(scale);
        let mut caret = x as f32;
        let baseline = y as f32 + scaled.ascent();
        let mut outlines = Vec::new();
        for c in text.chars() {
            let id = font.glyph_id(c);
            let glyph = id.with_scale_and_position(scale, ab_glyph::point(caret, baseline));
            caret += scaled.h_advance(id);
            if let Some(outlined) = font.outline_glyph(glyph) {
                outlines.push(outlined);
            }
        }
        for outlined in outlines {
            let bounds = outlined.px_bounds();
            outlined.draw(|gx, gy, coverage| {
                self.blend(
                    bounds.min.x as i64 + i64::from(gx),
                    bounds.min.y as i64 + i64::from(gy),
                    color,
                    coverage,
                );
            });
        }
        f64::from(caret) - x
    }

    fn text_width(&self, size: f32, text: &str) -> f64 {
        self.font.map_or(0.0, |font| {
            let scaled = font.as_scaled(PxScale::from(size));
            text.chars()
                .map(|c| f64::from(scaled.h_advance(font.glyph_id(c))))
                .sum()
        })
    }

    fn write_png(&self, path: &Path) -> Result<(), PlotError> {
        let error = |message: String| PlotError::Write {
            path: path.display().to_string(),
            message,
        };
        let file = std::fs::File::create(path).map_err(|e| error(e.to_string()))?;
        let mut encoder = png::Encoder::new(
            std::io::BufWriter::new(file),
            self.width as u32,
            self.height as u32,
        );
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(|e| error(e.to_string()))?;
        let bytes: Vec<u8> = self.pixels.iter().flatten().copied().collect();
        writer
            .write_image_data(&bytes)
            .map_err(|e| error(e.to_string()))?;
        writer.finish().map_err(|e| error(e.to_string()))
    }
}

/// Five or so round tick values covering [low, high].
fn ticks(low: f64, high: f64) -> Vec<f64> {
    let span = high - low;
    if !span.is_finite() || span <= 0.0 {
        return vec![low];
    }
    let raw = span / 5.0;
    let magnitude = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * magnitude)
        .find(|&s| s >= raw)
        .unwrap_or(10.0 * magnitude);
    let first = (low / step).ceil() * step;
    (0..)
        .map(|i| first + f64::from(i) * step)
        .take_while(|&t| t <= high + step * 1e-9)
        .take(12)
        .collect()
}

/// A tick label: short, scientific for very small or large values.
fn label(value: f64) -> String {
    let magnitude = value.abs();
    if value == 0.0 {
        "0".to_owned()
    } else if !(1e-3..1e5).contains(&magnitude) {
        format!("{value:.1e}")
    } else {
        let text = format!("{value:.3}");
        text.trim_end_matches('0').trim_end_matches('.').to_owned()
    }
}

/// The [min, max] of the finite values, widened when flat.
fn range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (low, high) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !low.is_finite() {
        return None;
    }
    if high - low < 1e-12 {
        let pad = if low == 0.0 { 1.0 } else { 0.1 * low.abs() };
        return Some((low - pad, high + pad));
    }
    let pad = 0.05 * (high - low);
    Some((low - pad, high + pad))
}

/// One panel: `points` (x, y) in the rectangle at (left, top) of `width` × `height`.
fn panel(
    canvas: &mut Canvas<'_>,
    rect: (f64, f64, f64, f64),
    title: &str,
    x_label: &str,
    points: &[(f64, f64)],
) {
    let (left, top, width, height) = rect;
    let margin_left = 70.0;
    let margin_bottom = 36.0;
    let margin_top = 24.0;
    let plot_left = left + margin_left;
    let plot_top = top + margin_top;
    let plot_width = width - margin_left - 16.0;
    let plot_height = height - margin_top - margin_bottom;
    canvas.text(plot_left, top + 2.0, 15.0, title, BLACK);
    let (Some((x_low, x_high)), Some((y_low, y_high))) = (
        range(points.iter().map(|p| p.0)),
        range(points.iter().map(|p| p.1)),
    ) else {
        canvas.text(
            plot_left + 10.0,
            plot_top + 20.0,
            13.0,
            "no finite values",
            BLACK,
        );
        return;
    };
    let to_pixel = |(x, y): (f64, f64)| {
        (
            plot_left + (x - x_low) / (x_high - x_low) * plot_width,
            plot_top + (1.0 - (y - y_low) / (y_high - y_low)) * plot_height,
        )
    };
    let (l, t) = (plot_left as i64, plot_top as i64);
    let (r, b) = (
        (plot_left + plot_width) as i64,
        (plot_top + plot_height) as i64,
    );
    for tick in ticks(y_low, y_high) {
        let (_, y) = to_pixel((x_low, tick));
        canvas.horizontal(l, r, y as i64, GRID);
        let text = label(tick);
        let text_width = canvas.text_width(12.0, &text);
        canvas.text(plot_left - 6.0 - text_width, y - 8.0, 12.0, &text, BLACK);
    }
    for tick in ticks(x_low, x_high) {
        let (x, _) = to_pixel((tick, y_low));
        canvas.vertical(x as i64, t, b, GRID);
        let text = label(tick);
        let text_width = canvas.text_width(12.0, &text);
        canvas.text(
            x - text_width / 2.0,
            plot_top + plot_height + 4.0,
            12.0,
            &text,
            BLACK,
        );
    }
    canvas.horizontal(l, r, t, BLACK);
    canvas.horizontal(l, r, b, BLACK);
    canvas.vertical(l, t, b, BLACK);
    canvas.vertical(r, t, b, BLACK);
    let x_label_width = canvas.text_width(12.0, x_label);
    canvas.text(
        plot_left + plot_width - x_label_width,
        plot_top + plot_height + 18.0,
        12.0,
        x_label,
        BLACK,
    );
    let mut previous: Option<(f64, f64)> = None;
    for &point in points {
        if !(point.0.is_finite() && point.1.is_finite()) {
            previous = None;
            continue;
        }
        let pixel = to_pixel(point);
        match previous {
            Some(from) => canvas.line(from, pixel, LINE),
            None => canvas.line(pixel, pixel, LINE),
        }
        previous = Some(pixel);
    }
}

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
    std::fs::create_dir_all(out_dir).map_err(|e| PlotError::Write {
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
            panel(&mut canvas, rect, name, "iteration", &by_iteration);
            let rect = (half, top, half, ROW_HEIGHT as f64);
            panel(&mut canvas, rect, name, "wall time (min)", &by_minutes);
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
    let font = find_font();
    if font.is_none() {
        tracing::warn!(
            "no TrueType font found (set PPL_PLOT_FONT to a .ttf file): plots have no labels"
        );
    }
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
    fn ticks_are_round_and_cover_the_range() {
        let unit = ticks(0.0, 1.0);
        assert_eq!(unit.len(), 6);
        for (tick, expected) in unit.iter().zip([0.0, 0.2, 0.4, 0.6, 0.8, 1.0]) {
            assert!((tick - expected).abs() < 1e-12, "{unit:?}");
        }
        let t = ticks(-3.7, 12.2);
        assert!(t.len() >= 3 && t[0] >= -3.7 && *t.last().expect("ticks") <= 12.2);
        assert_eq!(ticks(1.0, 1.0), vec![1.0]);
        assert_eq!(label(0.25), "0.25");
        assert_eq!(label(2e-5), "2.0e-5");
        assert_eq!(label(0.0), "0");
    }

    #[test]
    fn a_short_runs_log_gives_non_empty_pngs_with_and_without_a_font() {
        let dir = tempfile::tempdir().expect("temp dir");
        let run_dir = dir.path();
        let mut log = TrainLog::create(&run_dir.join("train.mcap"), 0.0).expect("create");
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
