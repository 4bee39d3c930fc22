//! # isfm-recording: reading an MCAP file's messages without trusting a single length in it
//!
//! A recording is read after crashes, full disks and copies that went
//! wrong, so every length, count and size in it is checked against the
//! bytes that are actually there before anything is sliced or allocated:
//! the `mcap` crate's own reader allocates what a chunk header claims and
//! panics or aborts on a damaged one. The reader walks the data section
//! in file order (the layout every writer produces, summary or not) and
//! stops at the first record that does not hold together, keeping what
//! came before and saying at which byte it stopped.
//!
//! Record layouts are those of the MCAP specification
//! (<https://mcap.dev/spec>): a record is an opcode byte, a little-endian
//! u64 length and that many bytes; strings and byte arrays carry a u32
//! length, a chunk's records a u64 one.

#![deny(missing_docs)]

use std::collections::HashMap;

/// The magic at both ends of an MCAP file.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

const OP_SCHEMA: u8 = 0x03;
const OP_CHANNEL: u8 = 0x04;
const OP_MESSAGE: u8 = 0x05;
const OP_CHUNK: u8 = 0x06;
const OP_FOOTER: u8 = 0x02;
const OP_DATA_END: u8 = 0x0F;

/// The largest chunk this reader inflates. Writers close chunks at a few
/// MiB (the logger's and ROS 2's defaults are under 8 MiB); a claim above
/// this is damage, not data, and must not become an allocation.
const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// zstd cannot expand a block more than this (a 3-byte RLE block header
/// stands for at most 128 KiB), so a chunk that claims more per
/// compressed byte is damaged.
const ZSTD_MAX_RATIO: u64 = 1 << 16;

/// One message as the file holds it.
#[derive(Clone, Debug, PartialEq)]
pub struct RawMessage {
    /// Its channel's topic.
    pub topic: String,
    /// Its channel's schema name (empty for a channel without schema).
    pub schema: String,
    /// Its channel's message encoding (`cdr` for ROS 2, `json`, …; what
    /// the writer declared, unchecked).
    pub encoding: String,
    /// `log_time`, ns.
    pub log_time: u64,
    /// `publish_time`, ns.
    pub publish_time: u64,
    /// The payload.
    pub data: Vec<u8>,
}

/// Where and why reading stopped before the end of the data.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Damage {
    /// Byte offset in the file of the record that failed.
    pub offset: usize,
    /// What was wrong with it.
    pub reason: String,
}

impl std::fmt::Display for Damage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "byte {}: {}", self.offset, self.reason)
    }
}

/// What [`read_messages`] found.
#[derive(Clone, Debug, Default)]
pub struct Messages {
    /// Every message up to the end or to the damage, in file order.
    pub messages: Vec<RawMessage>,
    /// Why reading stopped early; `None` when the data section ended
    /// with its data-end record or a footer. A file that simply stops (a
    /// killed writer's) has its end here.
    pub damage: Option<Damage>,
}

/// Reads the messages of an MCAP file held in `bytes`. Only a file that
/// does not start with the MCAP magic is an error; anything after it that
/// does not hold together ends the reading with [`Messages::damage`].
pub fn read_messages(bytes: &[u8]) -> Result<Messages, String> {
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return Err("not an MCAP file (no magic at the start)".to_owned());
    }
    let mut reader = Reader::default();
    let mut pos = MAGIC.len();
    loop {
        let rest = &bytes[pos..];
        if rest.is_empty() {
            reader.stop(
                pos,
                "the file ends without a data-end record or footer: its writer did not close it"
                    .to_owned(),
            );
            break;
        }
        let Some((opcode, body, len)) = split_record(rest) else {
            let reason = if rest.len() < 9 {
                format!("a record header cut short ({} bytes)", rest.len())
            } else {
                format!(
                    "a record that claims more bytes than the {} left",
                    rest.len()
                )
            };
            reader.stop(pos, reason);
            break;
        };
        match opcode {
            OP_DATA_END | OP_FOOTER => break,
            OP_CHUNK => {
                if let Err((inner, reason)) = reader.chunk(body) {
                    // Offsets inside a chunk are into its inflated records,
                    // which have no place in the file: name the chunk.
                    let reason = match inner {
                        Some(at) => format!("chunk, record at byte {at} of its records: {reason}"),
                        None => format!("chunk: {reason}"),
                    };
                    reader.stop(pos, reason);
                    break;
                }
            }
            _ => {
                if let Err(reason) = reader.record(opcode, body) {
                    reader.stop(pos, reason);
                    break;
                }
            }
        }
        pos += len;
    }
    Ok(reader.out)
}

/// Splits off the record at the start of `bytes`: its opcode, its body
/// and its whole length, or `None` when the header or the body is cut.
fn split_record(bytes: &[u8]) -> Option<(u8, &[u8], usize)> {
    let mut c = Cursor(bytes);
    let opcode = c.u8().ok()?;
    let len = usize::try_from(c.u64().ok()?).ok()?;
    let body = c.take(len).ok()?;
    Some((opcode, body, 9 + len))
}

#[derive(Default)]
struct Reader {
    schemas: HashMap<u16, String>,
    /// Channel id → (topic, schema id, message encoding).
    channels: HashMap<u16, (String, u16, String)>,
    out: Messages,
}

impl Reader {
    fn stop(&mut self, offset: usize, reason: String) {
        self.out.damage = Some(Damage { offset, reason });
    }

    /// One record of the data section or of a chunk; those that carry no
    /// message (indexes, attachments, metadata, statistics) are passed
    /// over.
    fn record(&mut self, opcode: u8, body: &[u8]) -> Result<(), String> {
        let mut c = Cursor(body);
        match opcode {
            OP_SCHEMA => {
                let id = c.u16()?;
                let name = c.string()?;
                self.schemas.insert(id, name);
            }
            OP_CHANNEL => {
                let id = c.u16()?;
                let schema = c.u16()?;
                let topic = c.string()?;
                let encoding = c.string()?;
                if schema != 0 && !self.schemas.contains_key(&schema) {
                    return Err(format!(
                        "channel {id} ({topic}) uses undeclared schema {schema}"
                    ));
                }
                self.channels.insert(id, (topic, schema, encoding));
            }
            OP_MESSAGE => {
                let channel = c.u16()?;
                let _sequence = c.u32()?;
                let log_time = c.u64()?;
                let publish_time = c.u64()?;
                let Some((topic, schema, encoding)) = self.channels.get(&channel) else {
                    return Err(format!("a message on undeclared channel {channel}"));
                };
                self.out.messages.push(RawMessage {
                    topic: topic.clone(),
                    schema: self.schemas.get(schema).cloned().unwrap_or_default(),
                    encoding: encoding.clone(),
                    log_time,
                    publish_time,
                    data: c.0.to_vec(),
                });
            }
            _ => {}
        }
        Ok(())
    }

    /// A chunk: its records inflated, checked against their CRC and read
    /// one by one. The error carries the offset in the records of the
    /// one that failed, when it is one of them.
    fn chunk(&mut self, body: &[u8]) -> Result<(), (Option<usize>, String)> {
        let whole = |e: String| (None, e);
        let mut c = Cursor(body);
        let _start = c.u64().map_err(whole)?;
        let _end = c.u64().map_err(whole)?;
        let size = c.u64().map_err(whole)?;
        let crc = c.u32().map_err(whole)?;
        let compression = c.string().map_err(whole)?;
        let records_len = c.u64().map_err(whole)?;
        if records_len != c.0.len() as u64 {
            return Err(whole(format!(
                "its records claim {records_len} bytes, the chunk holds {}",
                c.0.len()
            )));
        }
        let stored = c.0;
        let inflated;
        let records: &[u8] = match compression.as_str() {
            "" => {
                if size != stored.len() as u64 {
                    return Err(whole(format!(
                        "uncompressed, yet it claims {size} bytes for {}",
                        stored.len()
                    )));
                }
                stored
            }
            "zstd" => {
                inflated = inflate_zstd(stored, size).map_err(whole)?;
                &inflated
            }
            other => {
                return Err(whole(format!(
                    "compression {other:?} is not one this build reads (zstd or none)"
                )))
            }
        };
        // A CRC of 0 means the writer did not compute one.
        if crc != 0 && crc32fast::hash(records) != crc {
            return Err(whole("its records do not match their CRC".to_owned()));
        }
        let mut pos = 0;
        while pos < records.len() {
            let Some((opcode, body, len)) = split_record(&records[pos..]) else {
                return Err((Some(pos), "a record cut short".to_owned()));
            };
            self.record(opcode, body).map_err(|e| (Some(pos), e))?;
            pos += len;
        }
        Ok(())
    }
}

/// Inflates a zstd chunk that claims `size` bytes, refusing a claim that
/// the data cannot back before allocating for it.
fn inflate_zstd(stored: &[u8], size: u64) -> Result<Vec<u8>, String> {
    let bound = (stored.len() as u64)
        .saturating_mul(ZSTD_MAX_RATIO)
        .min(MAX_CHUNK_BYTES);
    if size > bound {
        return Err(format!(
            "it claims {size} bytes inflated from {} (at most {bound})",
            stored.len()
        ));
    }
    if let Ok(Some(declared)) = zstd::zstd_safe::get_frame_content_size(stored) {
        if declared != size {
            return Err(format!("it claims {size} bytes, its zstd frame {declared}"));
        }
    }
    let capacity = usize::try_from(size).map_err(|_| format!("{size} bytes do not fit memory"))?;
    let out = zstd::bulk::decompress(stored, capacity).map_err(|e| format!("zstd: {e}"))?;
    if out.len() != capacity {
        return Err(format!("it claims {size} bytes, inflates to {}", out.len()));
    }
    Ok(out)
}

/// Little-endian fields off the front of a slice, each checked.
struct Cursor<'a>(&'a [u8]);

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        if n > self.0.len() {
            return Err(format!("{n} bytes claimed, {} left", self.0.len()));
        }
        let (head, tail) = self.0.split_at(n);
        self.0 = tail;
        Ok(head)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], String> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }

    fn u8(&mut self) -> Result<u8, String> {
        Ok(self.array::<1>()?[0])
    }

    fn u16(&mut self) -> Result<u16, String> {
        Ok(u16::from_le_bytes(self.array()?))
    }

    fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.array()?))
    }

    fn u64(&mut self) -> Result<u64, String> {
        Ok(u64::from_le_bytes(self.array()?))
    }

    fn string(&mut self) -> Result<String, String> {
        let n = self.u32()? as usize;
        let b = self.take(n)?;
        std::str::from_utf8(b)
            .map(str::to_owned)
            .map_err(|_| "a string that is not UTF-8".to_owned())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(op: u8, body: &[u8]) -> Vec<u8> {
        let mut r = vec![op];
        r.extend_from_slice(&(body.len() as u64).to_le_bytes());
        r.extend_from_slice(body);
        r
    }

    fn string(s: &str) -> Vec<u8> {
        let mut r = (s.len() as u32).to_le_bytes().to_vec();
        r.extend_from_slice(s.as_bytes());
        r
    }

    /// A file another writer could make: an uncompressed chunk (the
    /// logger always compresses), then data end and footer.
    fn uncompressed(crc_of: impl Fn(&[u8]) -> u32) -> Vec<u8> {
        let mut inner = rec(
            OP_SCHEMA,
            &[
                &1u16.to_le_bytes()[..],
                &string("isfm.ImuSample"),
                &string("x"),
                &0u32.to_le_bytes(),
            ]
            .concat(),
        );
        inner.extend(rec(
            OP_CHANNEL,
            &[
                &1u16.to_le_bytes()[..],
                &1u16.to_le_bytes(),
                &string("isfm/v/imu"),
                &string("x"),
                &0u32.to_le_bytes(),
            ]
            .concat(),
        ));
        for i in 0..3u8 {
            let mut m = 1u16.to_le_bytes().to_vec();
            m.extend_from_slice(&u32::from(i).to_le_bytes());
            m.extend_from_slice(&(1000 + u64::from(i)).to_le_bytes());
            m.extend_from_slice(&(5 * u64::from(i)).to_le_bytes());
            m.extend_from_slice(&[i; 4]);
            inner.extend(rec(OP_MESSAGE, &m));
        }
        let mut chunk = Vec::new();
        for x in [0u64, 10, inner.len() as u64] {
            chunk.extend_from_slice(&x.to_le_bytes());
        }
        chunk.extend_from_slice(&crc_of(&inner).to_le_bytes());
        chunk.extend(string(""));
        chunk.extend_from_slice(&(inner.len() as u64).to_le_bytes());
        chunk.extend_from_slice(&inner);
        let mut f = MAGIC.to_vec();
        f.extend(rec(OP_CHUNK, &chunk));
        f.extend(rec(OP_DATA_END, &0u32.to_le_bytes()));
        f.extend(rec(OP_FOOTER, &[0u8; 20]));
        f.extend_from_slice(MAGIC);
        f
    }

    #[test]
    fn an_uncompressed_chunk_is_read_and_its_crc_checked() {
        let good = read_messages(&uncompressed(crc32fast::hash)).unwrap();
        assert!(good.damage.is_none(), "{:?}", good.damage);
        assert_eq!(good.messages.len(), 3);
        assert_eq!(good.messages[2].topic, "isfm/v/imu");
        assert_eq!(good.messages[2].schema, "isfm.ImuSample");
        assert_eq!(good.messages[2].encoding, "x");
        assert_eq!(
            (good.messages[2].log_time, good.messages[2].publish_time),
            (1002, 10)
        );
        assert_eq!(good.messages[2].data, [2u8; 4]);
        // No CRC written: read all the same.
        assert_eq!(
            read_messages(&uncompressed(|_| 0)).unwrap().messages.len(),
            3
        );
        let bad = read_messages(&uncompressed(|b| crc32fast::hash(b) ^ 1)).unwrap();
        assert!(bad.messages.is_empty());
        let d = bad.damage.expect("damage");
        assert_eq!(d.offset, 8);
        assert!(d.reason.contains("CRC"), "{d}");
    }
}
