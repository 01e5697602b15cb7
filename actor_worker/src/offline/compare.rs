//! Several policies' evaluations side by side (`actor_worker compare`): the paper's Fig. 5A,
//! success rate per terrain and relative height with one bar per method (issue 18).
//!
//! Each method is one or more `eval.json` files that `actor_worker eval --out` wrote (e.g. one
//! for the flat tunnel and one for the stairs tunnels). A method's value in a cell is its
//! success rate averaged over the directions evaluated (forward, backward, left, right), as
//! the paper's Fig. 5A gives one bar per method and height; the table also lists the
//! directions one by one. Reports of different protocols (robots, seeds, duration, speed,
//! sampled actions) are refused: their rates do not compare.

use super::eval::{write_success_bar_plot, EvalCell, EvalDirection, EvalReport, EvalTerrain};
use common::plot::{Bar, FontVec, PngWriteError};
use std::path::{Path, PathBuf};

/// Why a comparison cannot be made.
#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    /// A `--report` argument is not `NAME=PATH`.
    #[error("`{0}` is not NAME=PATH (e.g. PPL=runs/eval-ppl/flat)")]
    Argument(String),
    /// A report file could not be read.
    #[error("reading {path}: {message}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause.
        message: String,
    },
    /// A report file is not an evaluation report.
    #[error("{path} is not an `actor_worker eval` report: {message}")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// Two reports were made under different protocols.
    #[error(
        "{path} was evaluated as {found}, {first_path} as {expected}: rates of different \
         protocols do not compare"
    )]
    Protocol {
        /// The report that differs.
        path: PathBuf,
        /// Its protocol.
        found: String,
        /// The first report's.
        first_path: PathBuf,
        /// The first report's protocol.
        expected: String,
    },
    /// One method has the same cell twice.
    #[error("{method} has {terrain} at {relative_height:.2}, {direction} twice ({path})")]
    DuplicateCell {
        /// The method.
        method: String,
        /// The cell's terrain.
        terrain: &'static str,
        /// Its relative height.
        relative_height: f32,
        /// Its direction.
        direction: &'static str,
        /// The report where it appeared the second time.
        path: PathBuf,
    },
    /// Nothing to compare.
    #[error("no reports given")]
    Empty,
    /// A plot could not be written.
    #[error(transparent)]
    Png(#[from] PngWriteError),
}

/// One method's evaluation: its name and every cell of its reports.
#[derive(Debug, Clone, PartialEq)]
pub struct MethodReport {
    /// The name in the table and the legend.
    pub name: String,
    /// Its cells, from all its reports.
    pub cells: Vec<EvalCell>,
}

/// Methods side by side under one protocol.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// The methods in the order given.
    pub methods: Vec<MethodReport>,
    /// Robots per cell and seed.
    pub robots: usize,
    /// Seeds per cell.
    pub seeds: usize,
}

/// The protocol of a report, as a comparable and printable value.
fn protocol(report: &EvalReport) -> String {
    format!(
        "{} robots × seeds {:?}, {} s at {} m/s, {} actions",
        report.robots,
        report.seeds,
        report.duration_s,
        report.speed_m_s,
        if report.sample_actions {
            "sampled"
        } else {
            "mean"
        }
    )
}

/// Reads `eval.json` at `path` (or inside `path`, a folder that `eval --out` wrote).
///
/// # Errors
/// [`CompareError::Read`] or [`CompareError::Malformed`], naming the file.
pub fn read_report(path: &Path) -> Result<EvalReport, CompareError> {
    let file = if path.is_dir() {
        path.join("eval.json")
    } else {
        path.to_path_buf()
    };
    let text = std::fs::read_to_string(&file).map_err(|e| CompareError::Read {
        path: file.clone(),
        message: e.to_string(),
    })?;
    serde_json::from_str(&text).map_err(|e| CompareError::Malformed {
        path: file,
        message: e.to_string(),
    })
}

impl Comparison {
    /// The comparison of `reports`, each `(method name, path, report)`; reports of one name
    /// are merged into one method, in first-seen order.
    ///
    /// # Errors
    /// [`CompareError::Protocol`] when two reports' protocols differ,
    /// [`CompareError::DuplicateCell`] when one method has a cell twice,
    /// [`CompareError::Empty`] without reports.
    pub fn new(reports: Vec<(String, PathBuf, EvalReport)>) -> Result<Self, CompareError> {
        let Some((_, first_path, first)) = reports.first() else {
            return Err(CompareError::Empty);
        };
        let (first_path, expected) = (first_path.clone(), protocol(first));
        let (robots, seeds) = (first.robots, first.seeds.len());
        let mut methods: Vec<MethodReport> = Vec::new();
        for (name, path, report) in reports {
            let found = protocol(&report);
            if found != expected {
                return Err(CompareError::Protocol {
                    path,
                    found,
                    first_path,
                    expected,
                });
            }
            let index = match methods.iter().position(|m| m.name == name) {
                Some(index) => index,
                None => {
                    methods.push(MethodReport {
                        name,
                        cells: Vec::new(),
                    });
                    methods.len() - 1
                }
            };
            let method = &mut methods[index];
            for cell in report.cells {
                if method
                    .cell(cell.terrain, cell.relative_height, cell.direction)
                    .is_some()
                {
                    return Err(CompareError::DuplicateCell {
                        method: method.name.clone(),
                        terrain: cell.terrain.name(),
                        relative_height: cell.relative_height,
                        direction: cell.direction.name(),
                        path,
                    });
                }
                method.cells.push(cell);
            }
        }
        Ok(Self {
            methods,
            robots,
            seeds,
        })
    }

    /// The terrains, and each one's relative heights, that any method has, in first-seen
    /// order.
    fn rows(&self) -> Vec<(EvalTerrain, Vec<f32>)> {
        let mut rows: Vec<(EvalTerrain, Vec<f32>)> = Vec::new();
        for cell in self.methods.iter().flat_map(|m| &m.cells) {
            let index = match rows.iter().position(|(t, _)| *t == cell.terrain) {
                Some(index) => index,
                None => {
                    rows.push((cell.terrain, Vec::new()));
                    rows.len() - 1
                }
            };
            if !rows[index].1.contains(&cell.relative_height) {
                rows[index].1.push(cell.relative_height);
            }
        }
        rows
    }

    /// The table in Markdown: a row per terrain and height, a column per method, each entry
    /// the mean over directions (%) and, after it, the directions one by one.
    pub fn to_markdown(&self) -> String {
        let mut text = format!(
            "Success rate (%), mean over directions [forward / backward / left / right]; {} \
             robots × {} seeds per cell\n\n| terrain | relative height |",
            self.robots, self.seeds
        );
        for method in &self.methods {
            text.push_str(&format!(" {} |", method.name));
        }
        text.push_str("\n|---|---:|");
        text.push_str(&"---:|".repeat(self.methods.len()));
        text.push('\n');
        for (terrain, heights) in self.rows() {
            for relative in heights {
                text.push_str(&format!("| {} | {relative:.2} |", terrain.name()));
                for method in &self.methods {
                    let entry = match method.direction_mean(terrain, relative) {
                        Some(bar) => {
                            let each: Vec<String> = EvalDirection::ALL
                                .iter()
                                .map(|&d| match method.cell(terrain, relative, d) {
                                    Some(c) => format!("{:.0}", 100.0 * c.success_mean),
                                    None => "–".to_owned(),
                                })
                                .collect();
                            format!("{:.1} [{}]", bar.value, each.join(" / "))
                        }
                        None => "–".to_owned(),
                    };
                    text.push_str(&format!(" {entry} |"));
                }
                text.push('\n');
            }
        }
        text.push_str("| mean of the cells all methods have | |");
        let shared = self.shared_cells();
        for method in &self.methods {
            let values: Vec<f64> = shared
                .iter()
                .filter_map(|&(t, h, d)| method.cell(t, h, d))
                .map(|c| 100.0 * c.success_mean)
                .collect();
            let mean = values.iter().sum::<f64>() / values.len().max(1) as f64;
            text.push_str(&format!(" {mean:.1} ({} cells) |", values.len()));
        }
        text.push('\n');
        text
    }

    /// The (terrain, height, direction) cells that every method has.
    fn shared_cells(&self) -> Vec<(EvalTerrain, f32, EvalDirection)> {
        let Some(first) = self.methods.first() else {
            return Vec::new();
        };
        first
            .cells
            .iter()
            .map(|c| (c.terrain, c.relative_height, c.direction))
            .filter(|&(t, h, d)| self.methods.iter().all(|m| m.cell(t, h, d).is_some()))
            .collect()
    }

    /// One PNG per terrain, `compare_<terrain>.png` in `out_dir`: success rate (%) against
    /// relative height, one bar per method (the mean over directions, ± the std over seeds
    /// of that mean), as the paper's Fig. 5A. Returns the files written.
    ///
    /// # Errors
    /// [`PngWriteError`] when a file cannot be written.
    pub fn write_plots(
        &self,
        out_dir: &Path,
        font: Option<&FontVec>,
    ) -> Result<Vec<PathBuf>, PngWriteError> {
        let names: Vec<&str> = self.methods.iter().map(|m| m.name.as_str()).collect();
        let mut written = Vec::new();
        for (terrain, heights) in self.rows() {
            let groups: Vec<(String, Vec<Option<Bar>>)> = heights
                .iter()
                .map(|&relative| {
                    let bars = self
                        .methods
                        .iter()
                        .map(|m| m.direction_mean(terrain, relative))
                        .collect();
                    (format!("{relative:.2}"), bars)
                })
                .collect();
            let title = format!(
                "{}: success rate (%), mean over directions, {} robots × {} seeds",
                terrain.name(),
                self.robots,
                self.seeds
            );
            let path = out_dir.join(format!("compare_{}.png", terrain.name()));
            write_success_bar_plot(
                &path,
                &title,
                200 + (40 * names.len() + 40) * groups.len(),
                &names,
                &groups,
                font,
            )?;
            written.push(path);
        }
        Ok(written)
    }
}

impl MethodReport {
    /// The cell at `terrain`, `relative` height and `direction`, if evaluated.
    fn cell(
        &self,
        terrain: EvalTerrain,
        relative: f32,
        direction: EvalDirection,
    ) -> Option<&EvalCell> {
        self.cells.iter().find(|c| {
            c.terrain == terrain && c.relative_height == relative && c.direction == direction
        })
    }

    /// Success (%) at `terrain` and `relative` height averaged over the directions
    /// evaluated there, with the std over seeds of that average; `None` if not evaluated.
    fn direction_mean(&self, terrain: EvalTerrain, relative: f32) -> Option<Bar> {
        let cells: Vec<&EvalCell> = self
            .cells
            .iter()
            .filter(|c| c.terrain == terrain && c.relative_height == relative)
            .collect();
        let seeds = cells.first()?.success_per_seed.len();
        let per_seed: Vec<f64> = (0..seeds)
            .map(|s| {
                cells
                    .iter()
                    .map(|c| c.success_per_seed.get(s).copied().unwrap_or(c.success_mean))
                    .sum::<f64>()
                    / cells.len() as f64
            })
            .collect();
        let mean = per_seed.iter().sum::<f64>() / seeds.max(1) as f64;
        let variance =
            per_seed.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / seeds.max(1) as f64;
        Some(Bar {
            value: 100.0 * mean,
            error: 100.0 * variance.sqrt(),
        })
    }
}

/// Parses `NAME=PATH`.
///
/// # Errors
/// [`CompareError::Argument`] without a `=` or with an empty side.
pub fn parse_report_argument(argument: &str) -> Result<(String, PathBuf), CompareError> {
    match argument.split_once('=') {
        Some((name, path)) if !name.is_empty() && !path.is_empty() => {
            Ok((name.to_owned(), PathBuf::from(path)))
        }
        _ => Err(CompareError::Argument(argument.to_owned())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(
        terrain: EvalTerrain,
        relative: f32,
        direction: EvalDirection,
        seeds: &[f64],
    ) -> EvalCell {
        let mean = seeds.iter().sum::<f64>() / seeds.len() as f64;
        EvalCell {
            terrain,
            relative_height: relative,
            height_m: relative * 0.2,
            direction,
            success_per_seed: seeds.to_vec(),
            success_mean: mean,
            success_std: 0.0,
            terminated_mean: 0.0,
            failed_reach_m: None,
        }
    }

    fn report(cells: Vec<EvalCell>) -> EvalReport {
        EvalReport {
            robots: 10,
            seeds: vec![1, 2],
            duration_s: 20.0,
            speed_m_s: 0.5,
            sample_actions: false,
            cells,
        }
    }

    fn flat(success: [f64; 4]) -> Vec<EvalCell> {
        EvalDirection::ALL
            .into_iter()
            .zip(success)
            .map(|(d, s)| cell(EvalTerrain::FlatTunnel, 1.5, d, &[s, s]))
            .collect()
    }

    #[test]
    fn methods_merge_their_reports_and_average_over_directions() {
        let stairs = vec![cell(
            EvalTerrain::StairsTunnelUp,
            1.25,
            EvalDirection::Forward,
            &[0.2, 0.4],
        )];
        let comparison = Comparison::new(vec![
            ("PPL".into(), "a".into(), report(flat([1.0, 1.0, 0.5, 0.5]))),
            ("PPL".into(), "b".into(), report(stairs)),
            (
                "baseline".into(),
                "c".into(),
                report(flat([0.5, 0.0, 0.0, 0.0])),
            ),
        ])
        .expect("comparison");
        assert_eq!(comparison.methods.len(), 2);
        let ppl = &comparison.methods[0];
        let bar = ppl
            .direction_mean(EvalTerrain::FlatTunnel, 1.5)
            .expect("flat");
        assert!((bar.value - 75.0).abs() < 1e-9 && bar.error.abs() < 1e-9);
        let stairs_bar = ppl
            .direction_mean(EvalTerrain::StairsTunnelUp, 1.25)
            .expect("stairs");
        assert!((stairs_bar.value - 30.0).abs() < 1e-9);
        assert!((stairs_bar.error - 10.0).abs() < 1e-9, "std over seeds");
        let table = comparison.to_markdown();
        assert!(
            table.contains(
                "| flat_tunnel | 1.50 | 75.0 [100 / 100 / 50 / 50] | 12.5 [50 / 0 / 0 / 0] |"
            ),
            "{table}"
        );
        assert!(
            table.contains("| stairs_tunnel_up | 1.25 | 30.0 [30 / – / – / –] | – |"),
            "{table}"
        );
        // Only the flat cells are shared: PPL 75, baseline 12.5.
        assert!(
            table.contains("75.0 (4 cells) | 12.5 (4 cells) |"),
            "{table}"
        );

        let dir = std::env::temp_dir().join(format!("ppl-compare-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let written = comparison.write_plots(&dir, None).expect("plots");
        assert_eq!(written.len(), 2);
        assert!(written.iter().all(|p| p.exists()));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn different_protocols_duplicate_cells_and_bad_files_are_refused() {
        let mut other = report(flat([1.0; 4]));
        other.robots = 20;
        let error = Comparison::new(vec![
            ("PPL".into(), "a".into(), report(flat([1.0; 4]))),
            ("baseline".into(), "b".into(), other),
        ])
        .expect_err("10 against 20 robots");
        assert!(error.to_string().contains("20 robots"), "{error}");
        let error = Comparison::new(vec![
            ("PPL".into(), "a".into(), report(flat([1.0; 4]))),
            ("PPL".into(), "b".into(), report(flat([0.0; 4]))),
        ])
        .expect_err("the same cells twice");
        assert!(
            matches!(error, CompareError::DuplicateCell { .. }),
            "{error}"
        );
        assert!(matches!(
            Comparison::new(Vec::new()),
            Err(CompareError::Empty)
        ));

        let dir = std::env::temp_dir().join(format!("ppl-compare-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        std::fs::write(dir.join("eval.json"), "{\"robots\": 3").expect("write");
        let error = read_report(&dir).expect_err("truncated");
        assert!(matches!(error, CompareError::Malformed { .. }), "{error}");
        assert!(error.to_string().contains("eval.json"), "{error}");
        let written = serde_json::to_string(&report(flat([0.5; 4]))).expect("json");
        std::fs::write(dir.join("eval.json"), written).expect("write");
        assert_eq!(read_report(&dir).expect("report"), report(flat([0.5; 4])));
        assert!(matches!(
            read_report(&dir.join("absent.json")),
            Err(CompareError::Read { .. })
        ));
        std::fs::remove_dir_all(&dir).ok();

        assert!(parse_report_argument("PPL=runs/x").is_ok());
        assert!(parse_report_argument("runs/x").is_err());
        assert!(parse_report_argument("=runs/x").is_err());
    }
}
