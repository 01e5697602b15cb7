//! The live view (feature `live_view`): a Foxglove WebSocket server that carries, while a
//! process runs, the same channels its MCAP recording gets. Open Foxglove, "Open connection",
//! "Foxglove WebSocket", `ws://HOST:PORT`, and the panels that read the file read the stream.
//!
//! Off by default: a process starts one only when asked (`--live-view HOST:PORT`). The server
//! is Foxglove's own SDK (`foxglove::WebSocketServer`, subprotocol `foxglove.sdk.v1`), so the
//! wire format is the one the app speaks. Messages go out only to clients subscribed to
//! their channel; with no client connected, mirroring a message costs one atomic check.

use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
use std::sync::{Arc, Mutex};

/// The live view could not be started.
#[derive(Debug, thiserror::Error)]
pub enum LiveViewError {
    /// The address is not `HOST:PORT`.
    #[error("live view address `{0}`: expected HOST:PORT, e.g. 127.0.0.1:8765")]
    Address(String),
    /// The server did not start (the port is taken, the host is not this machine's, …).
    #[error("live view on {address}: {message}")]
    Start {
        /// The address asked for.
        address: String,
        /// The cause.
        message: String,
    },
}

/// A running Foxglove WebSocket server and the channels advertised on it. Cheap to share
/// (`Arc`); every [`crate::mcap_file::McapWriter`] given it mirrors its channels here.
pub struct LiveView {
    context: Arc<Context>,
    server: Mutex<Option<foxglove::WebSocketServerHandle>>,
    port: u16,
}

impl std::fmt::Debug for LiveView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveView")
            .field("port", &self.port)
            .finish_non_exhaustive()
    }
}

impl LiveView {
    /// Starts a server on `address` (`HOST:PORT`; port 0 picks a free one, see
    /// [`LiveView::port`]) named `name` in the app's connection list. Must not be called from
    /// inside an async runtime (the SDK starts its own).
    ///
    /// # Errors
    /// [`LiveViewError`] when the address does not parse or the server cannot bind.
    pub fn start(address: &str, name: &str) -> Result<Arc<Self>, LiveViewError> {
        let (host, port) = address
            .rsplit_once(':')
            .and_then(|(host, port)| Some((host.trim_matches(['[', ']']), port.parse().ok()?)))
            .filter(|(host, _)| !host.is_empty())
            .ok_or_else(|| LiveViewError::Address(address.to_owned()))?;
        let context = Context::new();
        let server = WebSocketServer::new()
            .name(name)
            .bind(host, port)
            .context(&context)
            .start_blocking()
            .map_err(|e| LiveViewError::Start {
                address: address.to_owned(),
                message: e.to_string(),
            })?;
        let port = server.port();
        Ok(Arc::new(Self {
            context,
            server: Mutex::new(Some(server)),
            port,
        }))
    }

    /// The port the server listens on.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// Clients connected now.
    pub fn client_count(&self) -> usize {
        self.server
            .lock()
            .map_or(0, |server| server.as_ref().map_or(0, |s| s.client_count()))
    }

    /// Advertises a channel (the same one twice is one channel: a process that writes one
    /// recording after another keeps its topics).
    pub(crate) fn channel(
        &self,
        topic: &str,
        schema_name: &str,
        schema_encoding: &str,
        schema_data: &[u8],
        message_encoding: &str,
    ) -> Option<Arc<RawChannel>> {
        let schema = Schema::new(schema_name, schema_encoding, schema_data.to_vec());
        ChannelBuilder::new(topic)
            .message_encoding(message_encoding)
            .schema(schema)
            .context(&self.context)
            .build_raw()
            .ok()
    }

    /// Stops the server: clients are disconnected. Dropping the last handle does the same.
    pub fn stop(&self) {
        if let Some(server) = self.server.lock().ok().and_then(|mut s| s.take()) {
            // The shutdown handle waits for clients to close; dropping it aborts them at once.
            drop(server.stop());
        }
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Sends `data` on `channel` at `log_time_ns`.
pub(crate) fn send(channel: &RawChannel, log_time_ns: u64, data: &[u8]) {
    channel.log_with_meta(data, PartialMetadata::with_log_time(log_time_ns));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mcap_file::{object_schema, McapWriter};
    use serde_json::{json, Value};
    use std::net::TcpStream;
    use std::time::{Duration, Instant};
    use tungstenite::client::IntoClientRequest;
    use tungstenite::stream::MaybeTlsStream;
    use tungstenite::{Message, WebSocket};

    type Client = WebSocket<MaybeTlsStream<TcpStream>>;

    /// A client speaking the Foxglove WebSocket protocol as the app does.
    fn connect(port: u16) -> Client {
        let mut request = format!("ws://127.0.0.1:{port}")
            .into_client_request()
            .expect("request");
        request.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            "foxglove.sdk.v1".parse().expect("header"),
        );
        let (client, response) = tungstenite::connect(request).expect("connects");
        assert_eq!(
            response.headers()["sec-websocket-protocol"],
            "foxglove.sdk.v1"
        );
        if let MaybeTlsStream::Plain(stream) = client.get_ref() {
            stream
                .set_read_timeout(Some(Duration::from_millis(50)))
                .expect("timeout");
        }
        client
    }

    /// The next message within the read timeout, if any.
    fn next(client: &mut Client) -> Option<Message> {
        match client.read() {
            Ok(message) => Some(message),
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                None
            }
            Err(e) => panic!("live view connection: {e}"),
        }
    }

    /// Reads until an `advertise` of `topic` arrives; returns that channel's advertisement.
    fn advertised(client: &mut Client, topic: &str) -> Value {
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if let Some(Message::Text(text)) = next(client) {
                let message: Value = serde_json::from_str(&text).expect("server JSON");
                if message["op"] == "advertise" {
                    let channels = message["channels"].as_array().expect("channels");
                    if let Some(channel) = channels.iter().find(|c| c["topic"] == topic) {
                        return channel.clone();
                    }
                }
            }
        }
        panic!("`{topic}` was never advertised");
    }

    /// Writes `message` on `channel` until the client receives it on `subscription`;
    /// returns the log time and payload it carried (`messageData`: opcode 1, u32 subscription
    /// id, u64 log time, payload, little-endian).
    fn receive(
        client: &mut Client,
        writer: &mut McapWriter,
        channel: u16,
        subscription: u32,
        message: &Value,
    ) -> (u64, Value) {
        let deadline = Instant::now() + Duration::from_secs(10);
        let mut log_time_ns = 1_000;
        while Instant::now() < deadline {
            writer.write(channel, log_time_ns, message).expect("write");
            log_time_ns += 1_000;
            while let Some(frame) = next(client) {
                if let Message::Binary(data) = frame {
                    assert_eq!(data[0], 1, "messageData opcode");
                    let id = u32::from_le_bytes(data[1..5].try_into().expect("id"));
                    assert_eq!(id, subscription);
                    let time = u64::from_le_bytes(data[5..13].try_into().expect("time"));
                    return (time, serde_json::from_slice(&data[13..]).expect("payload"));
                }
            }
        }
        panic!("no message reached the subscriber");
    }

    #[test]
    fn a_recording_is_mirrored_to_a_subscribed_client() {
        let dir = tempfile::tempdir().expect("dir");
        let view = LiveView::start("127.0.0.1:0", "ppl-rs test").expect("starts");
        assert_ne!(view.port(), 0);
        let mut writer = McapWriter::create(&dir.path().join("live.mcap"), "test").expect("file");
        writer.mirror_to(Some(view.clone()));
        let metrics = writer
            .add_channel(
                "/metrics",
                "ppl.Metrics",
                &object_schema("ppl.Metrics", &["x"]),
            )
            .expect("channel");
        let mut client = connect(view.port());
        let advertisement = advertised(&mut client, "/metrics");
        assert_eq!(advertisement["encoding"], "json");
        assert_eq!(advertisement["schemaName"], "ppl.Metrics");
        assert_eq!(advertisement["schemaEncoding"], "jsonschema");
        let schema: Value =
            serde_json::from_str(advertisement["schema"].as_str().expect("schema")).expect("json");
        assert_eq!(schema["title"], "ppl.Metrics");
        assert_eq!(view.client_count(), 1);
        let subscribe = json!({"op": "subscribe", "subscriptions": [
            {"id": 7, "channelId": advertisement["id"]}
        ]});
        client
            .send(Message::text(subscribe.to_string()))
            .expect("subscribes");
        let (time, payload) = receive(&mut client, &mut writer, metrics, 7, &json!({"x": 1.5}));
        assert!(time >= 1_000 && time % 1_000 == 0, "{time}");
        assert_eq!(payload, json!({"x": 1.5}));

        // A channel added while the client is connected is advertised to it too, and raw
        // channels keep their encodings.
        let raw = writer
            .add_raw_channel(
                "/rt/lowstate",
                "unitree_go/msg/LowState",
                "ros2msg",
                b"uint8 x",
                "cdr",
            )
            .expect("raw channel");
        let advertisement = advertised(&mut client, "/rt/lowstate");
        assert_eq!(advertisement["encoding"], "cdr");
        assert_eq!(advertisement["schemaEncoding"], "ros2msg");
        assert_eq!(advertisement["schema"], "uint8 x");
        writer
            .write_bytes(raw, 5, &[0, 1, 0, 0, 9])
            .expect("raw write");

        // The file has every message, mirrored or not.
        let written = writer.messages();
        assert!(written >= 2);
        assert_eq!(writer.finish().expect("finish"), written);
        view.stop();
        assert_eq!(view.client_count(), 0);
    }

    #[test]
    fn bad_addresses_and_taken_ports_are_clear_errors() {
        for address in [
            "8765",
            "localhost",
            ":8765",
            "127.0.0.1:port",
            "127.0.0.1:70000",
        ] {
            let error = LiveView::start(address, "test").expect_err(address);
            assert!(
                matches!(error, LiveViewError::Address(_)),
                "{address}: {error}"
            );
            assert!(error.to_string().contains("HOST:PORT"));
        }
        let first = LiveView::start("127.0.0.1:0", "first").expect("starts");
        let taken = format!("127.0.0.1:{}", first.port());
        let error = LiveView::start(&taken, "second").expect_err("port taken");
        assert!(
            matches!(&error, LiveViewError::Start { address, .. } if *address == taken),
            "{error}"
        );
    }
}
