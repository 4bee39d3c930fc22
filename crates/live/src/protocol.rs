//! The Foxglove WebSocket protocol, version 1 (subprotocol
//! `foxglove.websocket.v1`), as far as a server that only publishes needs
//! it: the server's `serverInfo`, `advertise` and `status` (JSON text
//! frames), the client's `subscribe` and `unsubscribe`, and the binary
//! message-data frame.
//!
//! Everything a client sends is outside input: [`ClientMessage::parse`]
//! never panics and says what it could not read, and an operation this
//! server does not implement is [`ClientMessage::Other`], not an error
//! (Foxglove sends some, such as `subscribeConnectionGraph`, whatever the
//! server advertised).

use serde::Deserialize;
use serde_json::json;

/// The WebSocket subprotocol a Foxglove client asks for.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";

/// The opcode of a binary message-data frame (server to client).
pub const MESSAGE_DATA: u8 = 0x01;

/// Length of a message-data frame's header: opcode, subscription id
/// (u32), timestamp (u64).
pub const MESSAGE_DATA_HEADER: usize = 1 + 4 + 8;

/// One channel as the server advertises it: JSON messages described by a
/// JSON schema.
#[derive(Clone, Debug, PartialEq)]
pub struct Channel {
    /// The server's id for it, unique among its channels.
    pub id: u32,
    /// Topic, as Foxglove's panels show it (`/isfm/{vehicle}/pose`).
    pub topic: String,
    /// Schema name (`foxglove.PoseInFrame`): what Foxglove's 3-D panel
    /// recognises a message by.
    pub schema_name: String,
    /// The JSON schema.
    pub schema: String,
}

/// `serverInfo`, the first message a client receives: no capabilities
/// (the server only publishes; it takes no client channels, parameters
/// or services).
pub fn server_info(name: &str, session_id: &str) -> String {
    json!({
        "op": "serverInfo",
        "name": name,
        "capabilities": [],
        "supportedEncodings": [],
        "metadata": {},
        "sessionId": session_id,
    })
    .to_string()
}

/// `advertise` of `channels`, each `json`-encoded with a `jsonschema`.
pub fn advertise(channels: &[Channel]) -> String {
    let list: Vec<_> = channels
        .iter()
        .map(|c| {
            json!({
                "id": c.id,
                "topic": c.topic,
                "encoding": "json",
                "schemaName": c.schema_name,
                "schema": c.schema,
                "schemaEncoding": "jsonschema",
            })
        })
        .collect();
    json!({ "op": "advertise", "channels": list }).to_string()
}

/// The level of a [`status`] message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    /// Information.
    Info = 0,
    /// Something the client asked for was not done.
    Warning = 1,
    /// Something failed.
    Error = 2,
}

/// A `status` message, which Foxglove shows in its problems list.
pub fn status(level: Level, message: &str) -> String {
    json!({ "op": "status", "level": level as u8, "message": message }).to_string()
}

/// A binary message-data frame: opcode, the client's subscription id and
/// the message's timestamp in ns (both little-endian), then the message.
pub fn message_data(subscription: u32, timestamp_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(MESSAGE_DATA_HEADER + payload.len());
    out.push(MESSAGE_DATA);
    out.extend_from_slice(&subscription.to_le_bytes());
    out.extend_from_slice(&timestamp_ns.to_le_bytes());
    out.extend_from_slice(payload);
    out
}

/// A message-data frame read back: (subscription id, timestamp ns,
/// message), or `None` if `frame` is not one (a client's side of
/// [`message_data`], for tests and tools).
pub fn parse_message_data(frame: &[u8]) -> Option<(u32, u64, &[u8])> {
    if frame.len() < MESSAGE_DATA_HEADER || frame[0] != MESSAGE_DATA {
        return None;
    }
    let sub = u32::from_le_bytes(frame[1..5].try_into().ok()?);
    let ts = u64::from_le_bytes(frame[5..13].try_into().ok()?);
    Some((sub, ts, &frame[MESSAGE_DATA_HEADER..]))
}

/// One subscription a client asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
pub struct Subscription {
    /// The client's id for it, which the server's frames carry.
    pub id: u32,
    /// The channel subscribed to.
    #[serde(rename = "channelId")]
    pub channel_id: u32,
}

/// What a client sent in a text frame.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ClientMessage {
    /// `subscribe`.
    Subscribe(Vec<Subscription>),
    /// `unsubscribe`, by subscription id.
    Unsubscribe(Vec<u32>),
    /// A well-formed operation this server does not implement (its `op`).
    Other(String),
}

/// Why a client's text frame could not be read.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ParseError {
    /// Not JSON, or not an object with a string `op`.
    #[error("not a ws-protocol message: {0}")]
    NotAMessage(String),
    /// A known operation with the wrong fields.
    #[error("malformed {op}: {reason}")]
    Malformed {
        /// The operation.
        op: String,
        /// What was wrong.
        reason: String,
    },
}

impl ClientMessage {
    /// Reads a client's text frame.
    pub fn parse(text: &str) -> Result<ClientMessage, ParseError> {
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| ParseError::NotAMessage(e.to_string()))?;
        let Some(op) = value.get("op").and_then(|o| o.as_str()) else {
            return Err(ParseError::NotAMessage("no string `op`".to_owned()));
        };
        let malformed = |e: serde_json::Error| ParseError::Malformed {
            op: op.to_owned(),
            reason: e.to_string(),
        };
        match op {
            "subscribe" => {
                #[derive(Deserialize)]
                struct Subscribe {
                    subscriptions: Vec<Subscription>,
                }
                let s = Subscribe::deserialize(&value).map_err(malformed)?;
                Ok(ClientMessage::Subscribe(s.subscriptions))
            }
            "unsubscribe" => {
                #[derive(Deserialize)]
                struct Unsubscribe {
                    #[serde(rename = "subscriptionIds")]
                    subscription_ids: Vec<u32>,
                }
                let u = Unsubscribe::deserialize(&value).map_err(malformed)?;
                Ok(ClientMessage::Unsubscribe(u.subscription_ids))
            }
            other => Ok(ClientMessage::Other(other.to_owned())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_message_data_frame_is_opcode_subscription_timestamp_payload() {
        let f = message_data(0x0403_0201, 0x0c0b_0a09_0807_0605, b"{}");
        assert_eq!(
            f,
            [1, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, b'{', b'}'],
            "little-endian id and timestamp after opcode 1"
        );
        assert_eq!(
            parse_message_data(&f),
            Some((0x0403_0201, 0x0c0b_0a09_0807_0605, &b"{}"[..]))
        );
    }

    #[test]
    fn a_short_or_foreign_binary_frame_is_no_message() {
        assert_eq!(
            parse_message_data(&[1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]),
            None
        );
        assert_eq!(parse_message_data(&message_data(1, 2, b"")[..12]), None);
        let mut f = message_data(1, 2, b"x");
        f[0] = 2;
        assert_eq!(parse_message_data(&f), None);
        assert_eq!(
            parse_message_data(&message_data(1, 2, b"")),
            Some((1, 2, &[][..]))
        );
    }

    #[test]
    fn server_info_and_advertise_carry_the_fields_foxglove_reads() {
        let info: serde_json::Value = serde_json::from_str(&server_info("isfm", "s1")).unwrap();
        assert_eq!(info["op"], "serverInfo");
        assert_eq!(info["name"], "isfm");
        assert_eq!(info["sessionId"], "s1");
        assert!(info["capabilities"].as_array().unwrap().is_empty());
        let ch = Channel {
            id: 3,
            topic: "/isfm/v/pose".to_owned(),
            schema_name: "foxglove.PoseInFrame".to_owned(),
            schema: r#"{"type":"object"}"#.to_owned(),
        };
        let adv: serde_json::Value = serde_json::from_str(&advertise(&[ch])).unwrap();
        assert_eq!(adv["op"], "advertise");
        let c = &adv["channels"][0];
        assert_eq!(c["id"], 3);
        assert_eq!(c["topic"], "/isfm/v/pose");
        assert_eq!(c["encoding"], "json");
        assert_eq!(c["schemaName"], "foxglove.PoseInFrame");
        assert_eq!(c["schemaEncoding"], "jsonschema");
        // The schema travels as a string holding JSON, not as an object.
        assert_eq!(c["schema"], r#"{"type":"object"}"#);
        let st: serde_json::Value =
            serde_json::from_str(&status(Level::Warning, "no such channel")).unwrap();
        assert_eq!(st["op"], "status");
        assert_eq!(st["level"], 1);
    }

    #[test]
    fn subscribe_and_unsubscribe_parse() {
        assert_eq!(
            ClientMessage::parse(
                r#"{"op":"subscribe","subscriptions":[{"id":0,"channelId":1},{"id":7,"channelId":2}]}"#
            ),
            Ok(ClientMessage::Subscribe(vec![
                Subscription {
                    id: 0,
                    channel_id: 1
                },
                Subscription {
                    id: 7,
                    channel_id: 2
                }
            ]))
        );
        assert_eq!(
            ClientMessage::parse(r#"{"op":"unsubscribe","subscriptionIds":[0,7]}"#),
            Ok(ClientMessage::Unsubscribe(vec![0, 7]))
        );
        assert_eq!(
            ClientMessage::parse(r#"{"op":"subscribeConnectionGraph"}"#),
            Ok(ClientMessage::Other("subscribeConnectionGraph".to_owned()))
        );
    }

    #[test]
    fn a_malformed_client_message_is_an_error_not_a_panic() {
        for bad in [
            "",
            "not json",
            "[1,2]",
            r#"{"op":3}"#,
            r#"{"subscriptions":[]}"#,
        ] {
            assert!(
                matches!(ClientMessage::parse(bad), Err(ParseError::NotAMessage(_))),
                "{bad:?}"
            );
        }
        for bad in [
            r#"{"op":"subscribe"}"#,
            r#"{"op":"subscribe","subscriptions":[{"id":-1,"channelId":1}]}"#,
            r#"{"op":"subscribe","subscriptions":[{"id":1}]}"#,
            r#"{"op":"unsubscribe","subscriptionIds":"0"}"#,
            r#"{"op":"subscribe","subscriptions":[{"id":4294967296,"channelId":1}]}"#,
        ] {
            assert!(
                matches!(ClientMessage::parse(bad), Err(ParseError::Malformed { .. })),
                "{bad:?}"
            );
        }
    }
}
