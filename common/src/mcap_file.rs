//! MCAP files, the format every PPL-rs recording uses (feature `mcap`), mostly of JSON messages:
//! the learner's training log, the worker's episode scenes and deploy's run records. Each
//! JSON channel carries a JSON Schema, which Foxglove reads natively (its Plot, Raw Messages
//! and State Transitions panels; its own `foxglove.*` schemas by name in 3D). Raw channels
//! carry other encodings, e.g. the robot's own CDR bytes with their `ros2msg` schema.

use serde_json::Value;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

/// A recording could not be created or written.
#[derive(Debug, thiserror::Error)]
#[error("writing {path}: {message}")]
pub struct McapWriteError {
    /// The file.
    pub path: String,
    /// The cause.
    pub message: String,
}

/// A minimal JSON Schema: an object titled `title` with the named properties, each of any
/// type (Foxglove needs only the names to offer the fields; its own schemas it knows).
pub fn object_schema(title: &str, properties: &[&str]) -> Value {
    let properties: serde_json::Map<String, Value> = properties
        .iter()
        .map(|p| ((*p).to_owned(), serde_json::json!({})))
        .collect();
    serde_json::json!({ "title": title, "type": "object", "properties": properties })
}

/// An MCAP file being written, and optionally mirrored onto a live view.
pub struct McapWriter {
    writer: mcap::Writer<BufWriter<File>>,
    path: String,
    messages: u32,
    #[cfg(feature = "live_view")]
    live: Option<LiveMirror>,
}

/// The live view a writer mirrors to, and its channels there by the file's channel id.
#[cfg(feature = "live_view")]
struct LiveMirror {
    view: std::sync::Arc<crate::live_view::LiveView>,
    channels: BTreeMap<u16, std::sync::Arc<foxglove::RawChannel>>,
}

impl std::fmt::Debug for McapWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapWriter")
            .field("path", &self.path)
            .field("messages", &self.messages)
            .finish_non_exhaustive()
    }
}

impl McapWriter {
    fn error(&self, error: impl std::fmt::Display) -> McapWriteError {
        McapWriteError {
            path: self.path.clone(),
            message: error.to_string(),
        }
    }

    /// Creates (truncating) the file at `path`; `library` names the writer in the header.
    ///
    /// # Errors
    /// When the file cannot be created.
    pub fn create(path: &Path, library: &str) -> Result<Self, McapWriteError> {
        let display = path.display().to_string();
        let fail = |e: &dyn std::fmt::Display| McapWriteError {
            path: display.clone(),
            message: e.to_string(),
        };
        let file = File::create(path).map_err(|e| fail(&e))?;
        let writer = mcap::WriteOptions::new()
            .profile("")
            .library(library)
            .create(BufWriter::new(file))
            .map_err(|e| fail(&e))?;
        Ok(Self {
            writer,
            path: display,
            messages: 0,
            #[cfg(feature = "live_view")]
            live: None,
        })
    }

    /// Mirrors every channel added from now on, and every message written on it, onto
    /// `view` (`None`: the file only). Call it before adding channels.
    #[cfg(feature = "live_view")]
    pub fn mirror_to(&mut self, view: Option<std::sync::Arc<crate::live_view::LiveView>>) {
        self.live = view.map(|view| LiveMirror {
            view,
            channels: BTreeMap::new(),
        });
    }

    /// Adds a channel on `topic` whose messages are JSON of `schema` (a JSON Schema) named
    /// `schema_name`; returns its id for [`McapWriter::write`].
    ///
    /// # Errors
    /// When the records cannot be written.
    pub fn add_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: &Value,
    ) -> Result<u16, McapWriteError> {
        self.add_raw_channel(
            topic,
            schema_name,
            "jsonschema",
            schema.to_string().as_bytes(),
            "json",
        )
    }

    /// Adds a channel on `topic` of `message_encoding` (e.g. `cdr`) with a schema of
    /// `schema_encoding` (e.g. `ros2msg`); returns its id for [`McapWriter::write_bytes`].
    ///
    /// # Errors
    /// When the records cannot be written.
    pub fn add_raw_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_encoding: &str,
        schema_data: &[u8],
        message_encoding: &str,
    ) -> Result<u16, McapWriteError> {
        let schema_id = self
            .writer
            .add_schema(schema_name, schema_encoding, schema_data)
            .map_err(|e| self.error(e))?;
        let id = self
            .writer
            .add_channel(schema_id, topic, message_encoding, &BTreeMap::new())
            .map_err(|e| self.error(e))?;
        #[cfg(feature = "live_view")]
        if let Some(live) = &mut self.live {
            if let Some(channel) = live.view.channel(
                topic,
                schema_name,
                schema_encoding,
                schema_data,
                message_encoding,
            ) {
                live.channels.insert(id, channel);
            }
        }
        Ok(id)
    }

    /// Writes `message` on `channel` at `log_time_ns` (also its publish time).
    ///
    /// # Errors
    /// When the write fails.
    pub fn write(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        message: &Value,
    ) -> Result<(), McapWriteError> {
        self.write_bytes(channel, log_time_ns, message.to_string().as_bytes())
    }

    /// Writes the already encoded `data` on `channel` at `log_time_ns`.
    ///
    /// # Errors
    /// When the write fails.
    pub fn write_bytes(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), McapWriteError> {
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.messages,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| self.error(e))?;
        self.messages = self.messages.wrapping_add(1);
        #[cfg(feature = "live_view")]
        if let Some(channel) = self.live.as_ref().and_then(|l| l.channels.get(&channel)) {
            crate::live_view::send(channel, log_time_ns, data);
        }
        Ok(())
    }

    /// Pushes buffered records to the file (a reader sees them even if the process dies).
    ///
    /// # Errors
    /// When the write fails.
    pub fn flush(&mut self) -> Result<(), McapWriteError> {
        self.writer.flush().map_err(|e| self.error(e))
    }

    /// Messages written so far.
    pub fn messages(&self) -> u32 {
        self.messages
    }

    /// Writes the summary and closes the file; returns the number of messages.
    ///
    /// # Errors
    /// When the write fails.
    pub fn finish(mut self) -> Result<u32, McapWriteError> {
        self.writer.finish().map_err(|e| self.error(e))?;
        Ok(self.messages)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_read_back_on_their_channels() {
        let dir = std::env::temp_dir().join(format!("ppl-mcap-json-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("t.mcap");
        let mut writer = McapWriter::create(&path, "test").expect("create");
        let a = writer
            .add_channel("/a", "ppl.A", &object_schema("ppl.A", &["x"]))
            .expect("channel");
        let b = writer
            .add_channel("/b", "ppl.B", &object_schema("ppl.B", &["y"]))
            .expect("channel");
        writer
            .write(a, 10, &serde_json::json!({"x": 1}))
            .expect("write");
        writer
            .write(b, 20, &serde_json::json!({"y": 2}))
            .expect("write");
        assert_eq!(writer.finish().expect("finish"), 2);
        let bytes = std::fs::read(&path).expect("read");
        let messages: Vec<_> = mcap::MessageStream::new(&bytes)
            .expect("mcap")
            .map(|m| m.expect("message"))
            .collect();
        assert_eq!(messages.len(), 2);
        assert_eq!(messages[0].channel.topic, "/a");
        assert_eq!(messages[1].log_time, 20);
        let schema = messages[1].channel.schema.as_ref().expect("schema");
        assert_eq!(
            (schema.name.as_str(), schema.encoding.as_str()),
            ("ppl.B", "jsonschema")
        );
        let value: Value = serde_json::from_slice(&messages[1].data).expect("json");
        assert_eq!(value["y"], 2);
        std::fs::remove_dir_all(&dir).ok();
        let missing = McapWriter::create(&dir.join("no/such/dir/t.mcap"), "test");
        assert!(missing.is_err_and(|e| e.path.contains("no/such/dir")));
    }
}
