//! `runs/<name>/train.mcap`: the per-iteration metrics as an MCAP file that Foxglove opens
//! and plots (SPEC §8, issue 8).
//!
//! One channel per metric group, JSON messages with a JSON Schema, one message per
//! iteration, log time = the run's wall clock:
//!
//! | topic | fields |
//! |---|---|
//! | `/train/progress` | `iteration`, `wall_s`, `env_steps`, `tracking_lin_vel`, `mean_reward`, `policy_lag`, `collect_s`, `learn_s` |
//! | `/train/losses` | PPO losses, KL, clip fraction, entropy, grad norm, explained variance |
//! | `/train/estimator` | eq. 7 terms and the latent diagnostics |
//! | `/train/episode` | per-term reward rates, episode length, end reasons |
//! | `/train/curriculum` | mean level per terrain kind |
//! | `/train/charts` | throughput, learning rate, action σ, live workers, regularization scale |
//! | `/train/bus` | accepted, refused and lost messages |
//! | `/train/perf` | update timing |
//!
//! A metric `group/name` of `metrics.jsonl` is the field `name` on `/train/group`; a name
//! without a group is on `/train/progress`. In Foxglove: open the file, add a Plot panel and
//! plot e.g. `/train/progress.tracking_lin_vel` (x axis: log time, or a field such as
//! `/train/progress.iteration`); a Raw Messages panel shows a whole iteration.
//!
//! The file is flushed after every iteration, so a crashed run's log is readable up to its
//! last iteration. `metrics.jsonl` stays the record a resumed run continues: on resume the
//! log is rewritten from it ([`TrainLog::create_replaying`]).

use crate::metrics::IterationRecord;
use common::live_view::LiveView;
use common::mcap_file::{McapWriteError, McapWriter};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

/// Topic prefix of the training channels.
pub const TOPIC_PREFIX: &str = "/train/";
/// The group of metric names without a `group/` prefix.
pub const PROGRESS_GROUP: &str = "progress";

/// Why the training log could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum TrainLogError {
    /// File I/O failed.
    #[error("training log {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The MCAP library refused (a write failed, or the file is not MCAP).
    #[error("training log {path}: {message}")]
    Mcap {
        /// The file.
        path: String,
        /// What the library said.
        message: String,
    },
    /// A line of `metrics.jsonl` is not a JSON object of numbers.
    #[error("{path} line {line}: {message}")]
    BadRecord {
        /// The file.
        path: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
}

/// Splits a metric name into (group, field): `losses/value_loss` → (`losses`,
/// `value_loss`); `iteration` → (`progress`, `iteration`).
pub fn split_metric_name(name: &str) -> (&str, &str) {
    match name.split_once('/') {
        Some((group, field)) if !group.is_empty() && !field.is_empty() => (group, field),
        _ => (PROGRESS_GROUP, name),
    }
}

/// The metric name of `field` on `group` (inverse of [`split_metric_name`]).
pub fn metric_name(group: &str, field: &str) -> String {
    if group == PROGRESS_GROUP {
        field.to_owned()
    } else {
        format!("{group}/{field}")
    }
}

impl From<McapWriteError> for TrainLogError {
    fn from(error: McapWriteError) -> Self {
        TrainLogError::Mcap {
            path: error.path,
            message: error.message,
        }
    }
}

/// The JSON Schema of one group's message: every field a number (null when not finite).
fn group_schema(group: &str, fields: &[&str]) -> serde_json::Value {
    let number = serde_json::json!({ "type": ["number", "null"] });
    let properties: serde_json::Map<String, serde_json::Value> = fields
        .iter()
        .map(|field| ((*field).to_owned(), number.clone()))
        .collect();
    serde_json::json!({
        "title": format!("ppl.train.{group}"),
        "description": format!("PPL-rs training metrics, group `{group}`, one message per learner iteration"),
        "type": "object",
        "properties": properties,
        "additionalProperties": number,
    })
}

/// The MCAP training log being written.
pub struct TrainLog {
    writer: McapWriter,
    channels: BTreeMap<String, u16>,
    /// Unix time (ns) of the run's wall_s = 0.
    run_start_unix_ns: u64,
}

impl TrainLog {
    /// Creates (truncating) the log at `path`, mirrored onto `live` when given. `wall_s_now`
    /// is the run's wall time now (non-zero on resume), which fixes the unix time of its
    /// start.
    ///
    /// # Errors
    /// [`TrainLogError`] when the file cannot be created.
    pub fn create(
        path: &Path,
        wall_s_now: f64,
        live: Option<Arc<LiveView>>,
    ) -> Result<Self, TrainLogError> {
        let mut writer =
            McapWriter::create(path, concat!("ppl-rs learner ", env!("CARGO_PKG_VERSION")))?;
        writer.mirror_to(live);
        let now_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        let run_start_unix_ns = now_ns.saturating_sub((wall_s_now.max(0.0) * 1e9) as u64);
        Ok(Self {
            writer,
            channels: BTreeMap::new(),
            run_start_unix_ns,
        })
    }

    /// Creates the log at `path` (mirrored onto `live`) and writes the records already in `metrics_jsonl` (a
    /// resumed run's history) into it first.
    ///
    /// # Errors
    /// [`TrainLogError`] when a file cannot be read or written, or a line is not a record.
    pub fn create_replaying(
        path: &Path,
        metrics_jsonl: &Path,
        wall_s_now: f64,
        live: Option<Arc<LiveView>>,
    ) -> Result<Self, TrainLogError> {
        let mut log = Self::create(path, wall_s_now, live)?;
        if metrics_jsonl.exists() {
            for record in read_metrics_jsonl(metrics_jsonl)? {
                log.append(&record)?;
            }
        }
        Ok(log)
    }

    fn channel(&mut self, group: &str, fields: &[&str]) -> Result<u16, TrainLogError> {
        if let Some(&id) = self.channels.get(group) {
            return Ok(id);
        }
        let id = self.writer.add_channel(
            &format!("{TOPIC_PREFIX}{group}"),
            &format!("ppl.train.{group}"),
            &group_schema(group, fields),
        )?;
        self.channels.insert(group.to_owned(), id);
        Ok(id)
    }

    /// Writes one iteration: a message on each group's channel, then flushes.
    ///
    /// # Errors
    /// [`TrainLogError::Mcap`] when a write fails.
    pub fn append(&mut self, record: &IterationRecord) -> Result<(), TrainLogError> {
        let mut groups: BTreeMap<&str, Vec<(&str, f64)>> = BTreeMap::new();
        for (name, &value) in &record.values {
            let (group, field) = split_metric_name(name);
            groups.entry(group).or_default().push((field, value));
        }
        let wall_s = record.values.get("wall_s").copied().unwrap_or(0.0);
        let log_time = self
            .run_start_unix_ns
            .saturating_add((wall_s.max(0.0) * 1e9) as u64);
        for (group, fields) in groups {
            let names: Vec<&str> = fields.iter().map(|(field, _)| *field).collect();
            let channel_id = self.channel(group, &names)?;
            let object: serde_json::Map<String, serde_json::Value> = fields
                .iter()
                .map(|&(field, value)| {
                    let json = serde_json::Number::from_f64(value)
                        .map_or(serde_json::Value::Null, serde_json::Value::Number);
                    (field.to_owned(), json)
                })
                .collect();
            self.writer
                .write(channel_id, log_time, &serde_json::Value::Object(object))?;
        }
        Ok(self.writer.flush()?)
    }

    /// Writes the summary and closes the file.
    ///
    /// # Errors
    /// [`TrainLogError::Mcap`] when the final write fails.
    pub fn finish(self) -> Result<(), TrainLogError> {
        self.writer.finish()?;
        Ok(())
    }
}

/// Reads `metrics.jsonl` into records (`null` values become NaN).
///
/// # Errors
/// [`TrainLogError::Io`] or [`TrainLogError::BadRecord`] naming the line.
pub fn read_metrics_jsonl(path: &Path) -> Result<Vec<IterationRecord>, TrainLogError> {
    let display = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| TrainLogError::Io {
        path: display.clone(),
        source,
    })?;
    let mut records = Vec::new();
    for (index, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let bad = |message: String| TrainLogError::BadRecord {
            path: display.clone(),
            line: index + 1,
            message,
        };
        let value: serde_json::Value =
            serde_json::from_str(line).map_err(|e| bad(e.to_string()))?;
        let object = value
            .as_object()
            .ok_or_else(|| bad("not a JSON object".to_owned()))?;
        let mut values = BTreeMap::new();
        for (name, value) in object {
            let number = match value {
                serde_json::Value::Null => f64::NAN,
                other => other
                    .as_f64()
                    .ok_or_else(|| bad(format!("`{name}` is not a number")))?,
            };
            values.insert(name.clone(), number);
        }
        records.push(IterationRecord { values });
    }
    Ok(records)
}

/// Every metric series of a training log: name → (iteration, wall_s, value) per iteration,
/// in file order.
pub type MetricSeries = BTreeMap<String, Vec<(f64, f64, f64)>>;

/// Reads a training log (finished, or cut off by a crash: what precedes the cut is read).
///
/// # Errors
/// [`TrainLogError`] when the file cannot be read, is not MCAP, or holds no training
/// channel.
pub fn read_train_log(path: &Path) -> Result<MetricSeries, TrainLogError> {
    let display = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| TrainLogError::Io {
        path: display.clone(),
        source,
    })?;
    // (iteration sequence) → (metric → value), assembled across the group channels.
    let mut iterations: BTreeMap<u32, BTreeMap<String, f64>> = BTreeMap::new();
    let stream = mcap::MessageStream::new(&bytes).map_err(|e| TrainLogError::Mcap {
        path: display.clone(),
        message: e.to_string(),
    })?;
    for message in stream {
        let message = match message {
            Ok(message) => message,
            // A crash cuts the file: keep what came before.
            Err(error) if !iterations.is_empty() => {
                let file = display.clone();
                tracing::warn!(%error, file, "training log ends early");
                break;
            }
            Err(error) => {
                return Err(TrainLogError::Mcap {
                    path: display,
                    message: error.to_string(),
                })
            }
        };
        let Some(group) = message.channel.topic.strip_prefix(TOPIC_PREFIX) else {
            continue;
        };
        let Ok(serde_json::Value::Object(object)) =
            serde_json::from_slice::<serde_json::Value>(&message.data)
        else {
            continue;
        };
        let entry = iterations.entry(message.sequence).or_default();
        for (field, value) in object {
            entry.insert(
                metric_name(group, &field),
                value.as_f64().unwrap_or(f64::NAN),
            );
        }
    }
    if iterations.is_empty() {
        return Err(TrainLogError::Mcap {
            path: display,
            message: format!("no messages on {TOPIC_PREFIX}* channels"),
        });
    }
    let mut series = MetricSeries::new();
    for values in iterations.values() {
        let iteration = values.get("iteration").copied().unwrap_or(f64::NAN);
        let wall_s = values.get("wall_s").copied().unwrap_or(f64::NAN);
        for (name, &value) in values {
            series
                .entry(name.clone())
                .or_default()
                .push((iteration, wall_s, value));
        }
    }
    Ok(series)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(iteration: f64, tracking: f64) -> IterationRecord {
        IterationRecord {
            values: BTreeMap::from([
                ("iteration".to_owned(), iteration),
                ("wall_s".to_owned(), 2.0 * iteration),
                ("tracking_lin_vel".to_owned(), tracking),
                ("losses/value_loss".to_owned(), 0.5 / iteration),
                ("curriculum/flat_tunnel_mean_level".to_owned(), iteration),
                ("episode/length_steps".to_owned(), f64::NAN),
            ]),
        }
    }

    #[test]
    fn names_split_into_groups_and_back() {
        assert_eq!(
            split_metric_name("losses/value_loss"),
            ("losses", "value_loss")
        );
        assert_eq!(split_metric_name("iteration"), ("progress", "iteration"));
        assert_eq!(split_metric_name("/odd"), ("progress", "/odd"));
        assert_eq!(metric_name("losses", "value_loss"), "losses/value_loss");
        assert_eq!(metric_name("progress", "iteration"), "iteration");
    }

    #[test]
    fn the_log_opens_with_the_mcap_reader_and_holds_every_iteration() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("train.mcap");
        let mut log = TrainLog::create(&path, 0.0, None).expect("create");
        for iteration in 1..=3 {
            log.append(&record(f64::from(iteration), 0.1 * f64::from(iteration)))
                .expect("append");
        }
        log.finish().expect("finish");

        let bytes = std::fs::read(&path).expect("read");
        let summary = mcap::Summary::read(&bytes)
            .expect("summary parses")
            .expect("a finished file has a summary");
        let mut topics: Vec<(String, String, String, String)> = summary
            .channels
            .values()
            .map(|channel| {
                let schema = channel.schema.as_ref().expect("every channel has a schema");
                (
                    channel.topic.clone(),
                    channel.message_encoding.clone(),
                    schema.name.clone(),
                    schema.encoding.clone(),
                )
            })
            .collect();
        topics.sort();
        let expected: Vec<(String, String, String, String)> =
            ["curriculum", "episode", "losses", "progress"]
                .iter()
                .map(|group| {
                    (
                        format!("/train/{group}"),
                        "json".to_owned(),
                        format!("ppl.train.{group}"),
                        "jsonschema".to_owned(),
                    )
                })
                .collect();
        assert_eq!(topics, expected);
        let stats = summary.stats.expect("statistics");
        assert_eq!(stats.message_count, 12);

        let series = read_train_log(&path).expect("read back");
        let tracking = &series["tracking_lin_vel"];
        assert_eq!(tracking.len(), 3);
        assert_eq!(tracking[2], (3.0, 6.0, 0.1 * 3.0));
        assert!(series["episode/length_steps"][0].2.is_nan());
        assert_eq!(series["curriculum/flat_tunnel_mean_level"][1].2, 2.0);
    }

    #[test]
    fn a_cut_off_log_is_read_up_to_the_cut_and_garbage_is_an_error() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("train.mcap");
        let mut log = TrainLog::create(&path, 10.0, None).expect("create");
        for iteration in 1..=4 {
            log.append(&record(f64::from(iteration), 0.5))
                .expect("append");
        }
        // No finish: the process died. Every iteration was flushed.
        drop(log);
        let series = read_train_log(&path).expect("readable without a summary");
        assert_eq!(series["iteration"].len(), 4);

        std::fs::write(&path, b"not an mcap file").expect("write");
        let error = read_train_log(&path).expect_err("garbage");
        assert!(error.to_string().contains("train.mcap"), "{error}");
    }

    #[test]
    fn replaying_metrics_jsonl_rebuilds_the_log_and_bad_lines_are_named() {
        let dir = tempfile::tempdir().expect("temp dir");
        let jsonl = dir.path().join("metrics.jsonl");
        std::fs::write(
            &jsonl,
            "{\"iteration\":1,\"wall_s\":2.0,\"tracking_lin_vel\":0.4}\n{\"iteration\":2,\"wall_s\":4.0,\"tracking_lin_vel\":null}\n",
        )
        .expect("write");
        let path = dir.path().join("train.mcap");
        let mut log = TrainLog::create_replaying(&path, &jsonl, 4.0, None).expect("replay");
        log.append(&record(3.0, 0.6)).expect("append");
        log.finish().expect("finish");
        let series = read_train_log(&path).expect("read");
        let tracking: Vec<f64> = series["tracking_lin_vel"].iter().map(|p| p.2).collect();
        assert_eq!(tracking.len(), 3);
        assert_eq!(tracking[0], 0.4);
        assert!(tracking[1].is_nan());

        std::fs::write(&jsonl, "{\"iteration\":1}\n[1,2]\n").expect("write");
        let error = read_metrics_jsonl(&jsonl).expect_err("line 2 is no object");
        assert!(error.to_string().contains("line 2"), "{error}");
    }
}
