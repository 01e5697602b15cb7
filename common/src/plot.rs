//! Plots without system libraries: an RGB raster with lines, boxes and TrueType text, written
//! as PNG by the `png` crate (feature `plot`). The learner's training plots and the
//! evaluation's success-rate plots both draw with it (issue 8 §2, §4).
//!
//! Text uses a TrueType font found on the system (DejaVu Sans, Liberation Sans, Arial …, or
//! the file named by `PPL_PLOT_FONT`); without one, figures are drawn without text.

/// A loaded TrueType font ([`find_font`]).
pub use ab_glyph::FontVec;
use ab_glyph::{Font, PxScale, ScaleFont};
use std::path::{Path, PathBuf};

/// A PNG could not be written.
#[derive(Debug, thiserror::Error)]
#[error("writing {path}: {message}")]
pub struct PngWriteError {
    /// The file.
    pub path: String,
    /// The cause.
    pub message: String,
}

/// An sRGB colour.
pub type Rgb = [u8; 3];
/// Background.
pub const WHITE: Rgb = [255, 255, 255];
/// Text and axes.
pub const BLACK: Rgb = [20, 20, 20];
/// Grid lines.
pub const GRID: Rgb = [225, 225, 225];
/// The first series colour.
pub const LINE: Rgb = [31, 119, 180];
/// Series colours in order (matplotlib's tab10).
pub const SERIES_COLORS: [Rgb; 10] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
    [188, 189, 34],
    [23, 190, 207],
];

/// The colour of series `index` (cycling through [`SERIES_COLORS`]).
pub fn series_color(index: usize) -> Rgb {
    SERIES_COLORS[index % SERIES_COLORS.len()]
}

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

/// An RGB raster with lines, boxes and text, written as PNG.
pub struct Canvas<'f> {
    width: usize,
    height: usize,
    pixels: Vec<Rgb>,
    font: Option<&'f FontVec>,
}

impl<'f> Canvas<'f> {
    /// A white canvas; text is drawn with `font` (none: no text).
    pub fn new(width: usize, height: usize, font: Option<&'f FontVec>) -> Self {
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

    /// A 1-px horizontal line.
    pub fn horizontal(&mut self, x0: i64, x1: i64, y: i64, color: Rgb) {
        for x in x0.min(x1)..=x0.max(x1) {
            self.blend(x, y, color, 1.0);
        }
    }

    /// A 1-px vertical line.
    pub fn vertical(&mut self, x: i64, y0: i64, y1: i64, color: Rgb) {
        for y in y0.min(y1)..=y0.max(y1) {
            self.blend(x, y, color, 1.0);
        }
    }

    /// A 2-px line (Bresenham, each point a 2 × 2 dot).
    pub fn line(&mut self, from: (f64, f64), to: (f64, f64), color: Rgb) {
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
    pub fn text(&mut self, x: f64, y: f64, size: f32, text: &str, color: Rgb) -> f64 {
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

    /// Width of `text` at `size` px (0 without a font).
    pub fn text_width(&self, size: f32, text: &str) -> f64 {
        self.font.map_or(0.0, |font| {
            let scaled = font.as_scaled(PxScale::from(size));
            text.chars()
                .map(|c| f64::from(scaled.h_advance(font.glyph_id(c))))
                .sum()
        })
    }

    /// A filled rectangle (x, y, width, height in px).
    pub fn fill(&mut self, rect: (f64, f64, f64, f64), color: Rgb) {
        let (x, y, width, height) = rect;
        for py in y.round() as i64..(y + height).round() as i64 {
            for px in x.round() as i64..(x + width).round() as i64 {
                self.blend(px, py, color, 1.0);
            }
        }
    }

    /// Writes the canvas as an 8-bit RGB PNG.
    ///
    /// # Errors
    /// [`PngWriteError`] naming the file.
    pub fn write_png(&self, path: &Path) -> Result<(), PngWriteError> {
        let error = |message: String| PngWriteError {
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
pub fn ticks(low: f64, high: f64) -> Vec<f64> {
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
pub fn label(value: f64) -> String {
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

/// The [min, max] of the finite values, widened when flat and padded by 5 %.
pub fn range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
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

/// The drawing area of a panel and its data ranges.
#[derive(Debug, Clone, Copy)]
struct PlotArea {
    left: f64,
    top: f64,
    width: f64,
    height: f64,
    x: (f64, f64),
    y: (f64, f64),
}

impl PlotArea {
    /// The area inside `rect` = (left, top, width, height) after margins for ticks and title.
    fn inside(rect: (f64, f64, f64, f64), x: (f64, f64), y: (f64, f64)) -> Self {
        let (left, top, width, height) = rect;
        let (margin_left, margin_right, margin_top, margin_bottom) = (70.0, 16.0, 24.0, 36.0);
        Self {
            left: left + margin_left,
            top: top + margin_top,
            width: width - margin_left - margin_right,
            height: height - margin_top - margin_bottom,
            x,
            y,
        }
    }

    fn pixel(&self, (x, y): (f64, f64)) -> (f64, f64) {
        (
            self.left + (x - self.x.0) / (self.x.1 - self.x.0) * self.width,
            self.top + (1.0 - (y - self.y.0) / (self.y.1 - self.y.0)) * self.height,
        )
    }

    fn bottom(&self) -> f64 {
        self.top + self.height
    }

    /// Frame, y grid and ticks, and (with `numeric_x`) x grid and ticks, plus the x label.
    fn draw_axes(&self, canvas: &mut Canvas<'_>, x_label: &str, numeric_x: bool) {
        let (l, t) = (self.left as i64, self.top as i64);
        let (r, b) = ((self.left + self.width) as i64, self.bottom() as i64);
        for tick in ticks(self.y.0, self.y.1) {
            let (_, y) = self.pixel((self.x.0, tick));
            canvas.horizontal(l, r, y as i64, GRID);
            let text = label(tick);
            let text_width = canvas.text_width(12.0, &text);
            canvas.text(self.left - 6.0 - text_width, y - 8.0, 12.0, &text, BLACK);
        }
        if numeric_x {
            for tick in ticks(self.x.0, self.x.1) {
                let (x, _) = self.pixel((tick, self.y.0));
                canvas.vertical(x as i64, t, b, GRID);
                let text = label(tick);
                let text_width = canvas.text_width(12.0, &text);
                canvas.text(
                    x - text_width / 2.0,
                    self.bottom() + 4.0,
                    12.0,
                    &text,
                    BLACK,
                );
            }
        }
        canvas.horizontal(l, r, t, BLACK);
        canvas.horizontal(l, r, b, BLACK);
        canvas.vertical(l, t, b, BLACK);
        canvas.vertical(r, t, b, BLACK);
        let x_label_width = canvas.text_width(12.0, x_label);
        canvas.text(
            self.left + self.width - x_label_width,
            self.bottom() + 18.0,
            12.0,
            x_label,
            BLACK,
        );
    }
}

/// Writes "no finite values" where a panel has nothing to show.
fn empty_panel(canvas: &mut Canvas<'_>, rect: (f64, f64, f64, f64), title: &str) {
    let area = PlotArea::inside(rect, (0.0, 1.0), (0.0, 1.0));
    canvas.text(area.left, rect.1 + 2.0, 15.0, title, BLACK);
    canvas.text(
        area.left + 10.0,
        area.top + 20.0,
        13.0,
        "no finite values",
        BLACK,
    );
}

/// A line panel: `points` (x, y) joined in order (a non-finite point breaks the line), in
/// the rectangle `rect` = (left, top, width, height), with grid, ticks, title and x label.
pub fn line_panel(
    canvas: &mut Canvas<'_>,
    rect: (f64, f64, f64, f64),
    title: &str,
    x_label: &str,
    points: &[(f64, f64)],
) {
    lines_panel(canvas, rect, title, x_label, &[("", points)], None);
}

/// A panel of several named line series, each in its [`series_color`] with a legend (series
/// with an empty name get none); `y_range` fixes the y axis (else it spans the data). A
/// non-finite point breaks its line.
pub fn lines_panel(
    canvas: &mut Canvas<'_>,
    rect: (f64, f64, f64, f64),
    title: &str,
    x_label: &str,
    series: &[(&str, &[(f64, f64)])],
    y_range: Option<(f64, f64)>,
) {
    let all = || series.iter().flat_map(|(_, points)| points.iter());
    let (Some(x), Some(y)) = (
        range(all().map(|p| p.0)),
        y_range.or_else(|| range(all().map(|p| p.1))),
    ) else {
        empty_panel(canvas, rect, title);
        return;
    };
    let area = PlotArea::inside(rect, x, y);
    canvas.text(area.left, rect.1 + 2.0, 15.0, title, BLACK);
    area.draw_axes(canvas, x_label, true);
    for (index, (_, points)) in series.iter().enumerate() {
        let color = series_color(index);
        let mut previous: Option<(f64, f64)> = None;
        for &point in *points {
            if !(point.0.is_finite() && point.1.is_finite()) {
                previous = None;
                continue;
            }
            let pixel = area.pixel((point.0, point.1.clamp(y.0, y.1)));
            match previous {
                Some(from) => canvas.line(from, pixel, color),
                None => canvas.line(pixel, pixel, color),
            }
            previous = Some(pixel);
        }
    }
    let names: Vec<&str> = series.iter().map(|(name, _)| *name).collect();
    draw_legend(canvas, &area, &names);
}

/// A scatter panel: every series' points as small squares in its [`series_color`], with a
/// legend of the names (e.g. a 2-D embedding coloured by class).
pub fn scatter_panel(
    canvas: &mut Canvas<'_>,
    rect: (f64, f64, f64, f64),
    title: &str,
    series: &[(&str, &[(f64, f64)])],
) {
    let all = || {
        series
            .iter()
            .flat_map(|(_, points)| points.iter())
            .filter(|p| p.0.is_finite() && p.1.is_finite())
    };
    let (Some(x), Some(y)) = (range(all().map(|p| p.0)), range(all().map(|p| p.1))) else {
        empty_panel(canvas, rect, title);
        return;
    };
    let area = PlotArea::inside(rect, x, y);
    canvas.text(area.left, rect.1 + 2.0, 15.0, title, BLACK);
    area.draw_axes(canvas, "", true);
    for (index, (_, points)) in series.iter().enumerate() {
        let color = series_color(index);
        for &point in *points {
            if point.0.is_finite() && point.1.is_finite() {
                let (px, py) = area.pixel(point);
                canvas.fill((px - 1.5, py - 1.5, 3.0, 3.0), color);
            }
        }
    }
    let names: Vec<&str> = series.iter().map(|(name, _)| *name).collect();
    draw_legend(canvas, &area, &names);
}

/// The legend, top right inside the frame: a colour box and the name per non-empty name.
fn draw_legend(canvas: &mut Canvas<'_>, area: &PlotArea, names: &[&str]) {
    let mut x = area.left + area.width - 10.0;
    for (series, name) in names.iter().enumerate().rev() {
        if name.is_empty() {
            continue;
        }
        x -= canvas.text_width(12.0, name) + 22.0;
        canvas.fill((x, area.top + 8.0, 12.0, 12.0), series_color(series));
        canvas.text(x + 16.0, area.top + 5.0, 12.0, name, BLACK);
    }
}

/// One bar of a [`bar_panel`]: a value with a symmetric error (e.g. mean ± std).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bar {
    /// Bar height.
    pub value: f64,
    /// Half-length of the error bar (0: none).
    pub error: f64,
}

/// A grouped bar panel: one group per `groups` entry (its label under it), one bar per
/// series in each group, coloured by series ([`SERIES_COLORS`]) with a legend of
/// `series_names`; the y axis spans `y_range`. A missing bar (`None`) leaves a gap.
pub fn bar_panel(
    canvas: &mut Canvas<'_>,
    rect: (f64, f64, f64, f64),
    title: &str,
    x_label: &str,
    series_names: &[&str],
    groups: &[(String, Vec<Option<Bar>>)],
    y_range: (f64, f64),
) {
    if groups.is_empty() || series_names.is_empty() || y_range.1 <= y_range.0 {
        empty_panel(canvas, rect, title);
        return;
    }
    let area = PlotArea::inside(rect, (0.0, groups.len() as f64), y_range);
    canvas.text(area.left, rect.1 + 2.0, 15.0, title, BLACK);
    area.draw_axes(canvas, x_label, false);
    let bars_per_group = series_names.len() as f64;
    let bar_width = 0.8 / bars_per_group;
    for (index, (group_label, bars)) in groups.iter().enumerate() {
        let group_left = index as f64 + 0.1;
        for (series, bar) in bars.iter().enumerate() {
            let Some(bar) = bar.filter(|b| b.value.is_finite()) else {
                continue;
            };
            let color = series_color(series);
            let x0 = group_left + series as f64 * bar_width;
            let value = bar.value.clamp(y_range.0, y_range.1);
            let (px0, py_top) = area.pixel((x0, value));
            let (px1, py_base) = area.pixel((x0 + bar_width * 0.9, y_range.0));
            canvas.fill((px0, py_top, (px1 - px0).max(1.0), py_base - py_top), color);
            if bar.error > 0.0 && bar.error.is_finite() {
                let centre = x0 + bar_width * 0.45;
                let low = (bar.value - bar.error).max(y_range.0);
                let high = (bar.value + bar.error).min(y_range.1);
                let (cx, y_low) = area.pixel((centre, low));
                let (_, y_high) = area.pixel((centre, high));
                canvas.vertical(cx as i64, y_high as i64, y_low as i64, BLACK);
                canvas.horizontal(cx as i64 - 4, cx as i64 + 4, y_high as i64, BLACK);
                canvas.horizontal(cx as i64 - 4, cx as i64 + 4, y_low as i64, BLACK);
            }
        }
        let (centre, _) = area.pixel((index as f64 + 0.5, y_range.0));
        let text_width = canvas.text_width(12.0, group_label);
        canvas.text(
            centre - text_width / 2.0,
            area.bottom() + 4.0,
            12.0,
            group_label,
            BLACK,
        );
    }
    draw_legend(canvas, &area, series_names);
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn bars_fill_their_height_in_their_series_colour() {
        let (width, height) = (400, 300);
        let mut canvas = Canvas::new(width, height, None);
        let rect = (0.0, 0.0, width as f64, height as f64);
        let groups = vec![(
            "1.10".to_owned(),
            vec![
                Some(Bar {
                    value: 100.0,
                    error: 0.0,
                }),
                None,
                Some(Bar {
                    value: 0.0,
                    error: 0.0,
                }),
            ],
        )];
        bar_panel(
            &mut canvas,
            rect,
            "t",
            "x",
            &["a", "b", "c"],
            &groups,
            (0.0, 100.0),
        );
        let area = PlotArea::inside(rect, (0.0, 1.0), (0.0, 100.0));
        // The first bar reaches the top of the area: its middle is the first series colour.
        let (x, _) = area.pixel((0.1 + 0.8 / 3.0 * 0.45, 50.0));
        let (_, y) = area.pixel((0.0, 50.0));
        assert_eq!(
            canvas.pixels[y as usize * width + x as usize],
            SERIES_COLORS[0]
        );
        // The missing second bar leaves the background.
        let (x, _) = area.pixel((0.1 + 0.8 / 3.0 * 1.45, 50.0));
        assert_eq!(canvas.pixels[y as usize * width + x as usize], WHITE);
    }

    #[test]
    fn scatter_points_and_lines_land_in_their_series_colour() {
        let (width, height) = (300, 200);
        let rect = (0.0, 0.0, width as f64, height as f64);
        let first = [(0.0, 0.0), (1.0, 1.0)];
        let second = [(0.5, 0.5)];
        let mut canvas = Canvas::new(width, height, None);
        scatter_panel(&mut canvas, rect, "s", &[("a", &first), ("b", &second)]);
        let x = range([0.0, 1.0].into_iter()).expect("range");
        let area = PlotArea::inside(rect, x, x);
        let at = |canvas: &Canvas<'_>, point: (f64, f64)| {
            let (px, py) = area.pixel(point);
            canvas.pixels[py.round() as usize * width + px.round() as usize]
        };
        assert_eq!(at(&canvas, (0.5, 0.5)), series_color(1));
        assert_eq!(at(&canvas, (1.0, 1.0)), series_color(0));
        let empty = at(&canvas, (0.3, 0.7));
        assert!(
            empty != series_color(0) && empty != series_color(1),
            "no point at (0.3, 0.7)"
        );

        let mut canvas = Canvas::new(width, height, None);
        let rising = [(0.0, 0.0), (1.0, 1.0)];
        let flat = [(0.0, 0.25), (1.0, 0.25)];
        lines_panel(
            &mut canvas,
            rect,
            "l",
            "x",
            &[("up", &rising), ("flat", &flat)],
            Some(x),
        );
        assert_eq!(at(&canvas, (0.5, 0.5)), series_color(0));
        assert_eq!(at(&canvas, (0.5, 0.25)), series_color(1));
    }
}
