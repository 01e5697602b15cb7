//! XCDR1 (plain CDR) encoding of the Unitree messages, as DDS puts them on the wire.
//!
//! A payload is the 4-byte encapsulation header — representation identifier (big-endian
//! `u16`: `0x0001` = CDR_LE, `0x0000` = CDR_BE) and two option bytes — followed by the
//! fields in `.msg` order. Each primitive is aligned to its own size relative to the first
//! byte after the header; structs add no alignment of their own; a fixed array is its
//! elements back to back. The robot (and Cyclone DDS on any little-endian host) sends
//! CDR_LE; this codec writes CDR_LE and reads both.
//!
//! Every message describes its fields once, through [`UnitreeMessage::visit_fields`]; the
//! CDR writer and reader, the CRC packing tests and the `.msg` schema test all walk that one
//! description, so the field order cannot drift between them.

use std::fmt::Debug;

/// Representation identifier of little-endian plain CDR, as the header's first two bytes.
pub const CDR_LE: [u8; 2] = [0x00, 0x01];
/// Representation identifier of big-endian plain CDR.
pub const CDR_BE: [u8; 2] = [0x00, 0x00];
/// Length of the encapsulation header.
pub const ENCAPSULATION_HEADER_LEN: usize = 4;

/// Byte order of a CDR payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ByteOrder {
    /// CDR_LE (what the Go2 sends).
    Little,
    /// CDR_BE.
    Big,
}

/// Why a payload does not decode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// Shorter than the encapsulation header.
    #[error("payload of {len} bytes is shorter than the 4-byte encapsulation header")]
    MissingHeader {
        /// Payload length.
        len: usize,
    },
    /// Not plain CDR (XCDR2 and parameter-list encodings are not used by the Go2).
    #[error("unsupported encapsulation {found:02x?} (expected CDR_LE 00 01 or CDR_BE 00 00)")]
    UnsupportedEncapsulation {
        /// The two identifier bytes found.
        found: [u8; 2],
    },
    /// The payload ends inside a field.
    #[error("payload truncated in field `{field}`: it needs {needed} bytes after the header, has {available}")]
    Truncated {
        /// Name of the field being read.
        field: &'static str,
        /// Bytes (after the header) the field needs to be complete.
        needed: usize,
        /// Bytes (after the header) present.
        available: usize,
    },
    /// More bytes follow the message than CDR's final padding (at most 3) explains.
    #[error("{extra} bytes follow the message (at most 3 bytes of padding are allowed)")]
    TrailingBytes {
        /// Bytes after the last field.
        extra: usize,
    },
}

/// A CDR primitive: fixed size, aligned to its size, with the IDL type name the `.msg` files
/// use.
pub trait Primitive: Copy + Default + PartialEq + Debug {
    /// Size and CDR alignment in bytes.
    const SIZE: usize;
    /// The `.msg`/IDL type name (`uint8`, `float32`, …).
    const IDL_TYPE: &'static str;
    /// Appends the little-endian bytes.
    fn put_le(self, out: &mut Vec<u8>);
    /// Reads the first [`Self::SIZE`] bytes of `bytes`.
    ///
    /// # Panics
    /// If `bytes` is shorter than [`Self::SIZE`] (the CDR reader checks before calling).
    fn read(bytes: &[u8], order: ByteOrder) -> Self;
    /// A value made from the low bits of `bits` (for randomised tests and fuzzing).
    fn from_bits_truncating(bits: u64) -> Self;
}

macro_rules! primitive {
    ($ty:ty, $idl:literal, $size:literal, $from_bits:expr) => {
        impl Primitive for $ty {
            const SIZE: usize = $size;
            const IDL_TYPE: &'static str = $idl;
            fn put_le(self, out: &mut Vec<u8>) {
                out.extend_from_slice(&self.to_le_bytes());
            }
            fn read(bytes: &[u8], order: ByteOrder) -> Self {
                let mut raw = [0u8; $size];
                raw.copy_from_slice(&bytes[..$size]);
                match order {
                    ByteOrder::Little => <$ty>::from_le_bytes(raw),
                    ByteOrder::Big => <$ty>::from_be_bytes(raw),
                }
            }
            fn from_bits_truncating(bits: u64) -> Self {
                let convert: fn(u64) -> $ty = $from_bits;
                convert(bits)
            }
        }
    };
}

primitive!(u8, "uint8", 1, |b| b as u8);
primitive!(i8, "int8", 1, |b| b as u8 as i8);
primitive!(u16, "uint16", 2, |b| b as u16);
primitive!(i16, "int16", 2, |b| b as u16 as i16);
primitive!(u32, "uint32", 4, |b| b as u32);
primitive!(i32, "int32", 4, |b| b as u32 as i32);
primitive!(f32, "float32", 4, |b| {
    let value = f32::from_bits(b as u32);
    // Keep randomised values comparable with `==`: NaN becomes a finite value.
    if value.is_nan() {
        (b as u32 >> 9) as f32
    } else {
        value
    }
});

/// Walks the fields of a message in `.msg` order. Implemented by the CDR writer and reader
/// (and by tests: schema listing, C-struct packing, random filling).
pub trait FieldVisitor {
    /// One primitive field.
    fn primitive<P: Primitive>(&mut self, name: &'static str, value: &mut P);
    /// A fixed-size array of primitives.
    fn primitive_array<P: Primitive>(&mut self, name: &'static str, values: &mut [P]);
    /// One nested message.
    fn message<M: UnitreeMessage>(&mut self, name: &'static str, value: &mut M);
    /// A fixed-size array of nested messages.
    fn message_array<M: UnitreeMessage>(&mut self, name: &'static str, values: &mut [M]);
}

/// A Unitree DDS message type (`unitree_go::msg::dds_::<MSG_NAME>_`).
pub trait UnitreeMessage: Clone + Default {
    /// The `.msg` file name without extension (`LowState`); the DDS type appends `_`.
    const MSG_NAME: &'static str;

    /// Visits every field in `.msg` order: the single description of the wire layout.
    fn visit_fields<V: FieldVisitor>(&mut self, visitor: &mut V);

    /// The DDS type name, e.g. `unitree_go::msg::dds_::LowState_`.
    fn dds_type_name() -> String {
        format!("unitree_go::msg::dds_::{}_", Self::MSG_NAME)
    }
}

/// Appends the CDR_LE payload (header included) of `message` to `out` (cleared first), so a
/// publisher can reuse one buffer.
pub fn encode_cdr_into<M: UnitreeMessage>(message: &M, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&CDR_LE);
    out.extend_from_slice(&[0x00, 0x00]);
    let mut writer = CdrWriter {
        out,
        origin: ENCAPSULATION_HEADER_LEN,
    };
    // The visitor walks `&mut`; encoding works on a copy (a few hundred bytes).
    message.clone().visit_fields(&mut writer);
}

/// The CDR_LE payload (header included) of `message`.
pub fn encode_cdr<M: UnitreeMessage>(message: &M) -> Vec<u8> {
    let mut out = Vec::with_capacity(1200);
    encode_cdr_into(message, &mut out);
    out
}

/// Decodes a CDR payload (header included).
///
/// # Errors
/// [`CdrError`] for a missing or unknown header, a payload that ends inside a field, or more
/// than 3 trailing bytes. Never panics, whatever the bytes.
pub fn decode_cdr<M: UnitreeMessage>(payload: &[u8]) -> Result<M, CdrError> {
    if payload.len() < ENCAPSULATION_HEADER_LEN {
        return Err(CdrError::MissingHeader { len: payload.len() });
    }
    let identifier = [payload[0], payload[1]];
    let order = match identifier {
        CDR_LE => ByteOrder::Little,
        CDR_BE => ByteOrder::Big,
        found => return Err(CdrError::UnsupportedEncapsulation { found }),
    };
    let mut reader = CdrReader {
        body: &payload[ENCAPSULATION_HEADER_LEN..],
        position: 0,
        order,
        error: None,
    };
    let mut message = M::default();
    message.visit_fields(&mut reader);
    if let Some(error) = reader.error {
        return Err(error);
    }
    let extra = reader.body.len() - reader.position;
    if extra > 3 {
        return Err(CdrError::TrailingBytes { extra });
    }
    Ok(message)
}

struct CdrWriter<'a> {
    out: &'a mut Vec<u8>,
    origin: usize,
}

impl CdrWriter<'_> {
    fn align(&mut self, alignment: usize) {
        while !(self.out.len() - self.origin).is_multiple_of(alignment) {
            self.out.push(0);
        }
    }
}

impl FieldVisitor for CdrWriter<'_> {
    fn primitive<P: Primitive>(&mut self, _name: &'static str, value: &mut P) {
        self.align(P::SIZE);
        value.put_le(self.out);
    }

    fn primitive_array<P: Primitive>(&mut self, name: &'static str, values: &mut [P]) {
        for value in values {
            self.primitive(name, value);
        }
    }

    fn message<M: UnitreeMessage>(&mut self, _name: &'static str, value: &mut M) {
        value.visit_fields(self);
    }

    fn message_array<M: UnitreeMessage>(&mut self, _name: &'static str, values: &mut [M]) {
        for value in values {
            value.visit_fields(self);
        }
    }
}

/// Reads fields in order; after the first error it stops reading and keeps that error.
struct CdrReader<'a> {
    body: &'a [u8],
    position: usize,
    order: ByteOrder,
    error: Option<CdrError>,
}

impl FieldVisitor for CdrReader<'_> {
    fn primitive<P: Primitive>(&mut self, name: &'static str, value: &mut P) {
        if self.error.is_some() {
            return;
        }
        let start = self.position.next_multiple_of(P::SIZE);
        let end = start + P::SIZE;
        match self.body.get(start..end) {
            Some(bytes) => {
                *value = P::read(bytes, self.order);
                self.position = end;
            }
            None => {
                self.error = Some(CdrError::Truncated {
                    field: name,
                    needed: end,
                    available: self.body.len(),
                });
            }
        }
    }

    fn primitive_array<P: Primitive>(&mut self, name: &'static str, values: &mut [P]) {
        for value in values {
            self.primitive(name, value);
        }
    }

    fn message<M: UnitreeMessage>(&mut self, _name: &'static str, value: &mut M) {
        value.visit_fields(self);
    }

    fn message_array<M: UnitreeMessage>(&mut self, _name: &'static str, values: &mut [M]) {
        for value in values {
            value.visit_fields(self);
        }
    }
}

/// The ROS package of the Go2's messages.
pub const ROS_PACKAGE: &str = "unitree_go";

/// The message's definition as an MCAP `ros2msg` schema (what Foxglove and the ROS 2 MCAP
/// tools decode CDR with): its fields as `.msg` lines, nested types written
/// `unitree_go/<Type>`, then every nested type once, each after a line of 80 `=` and
/// `MSG: unitree_go/<Type>`. Built from [`UnitreeMessage::visit_fields`], the same
/// description the codec encodes with, so schema and bytes cannot disagree. The schema's
/// name is `unitree_go/msg/<MSG_NAME>`.
pub fn ros2msg_definition<M: UnitreeMessage>() -> String {
    let mut sections: Vec<(&'static str, String)> = Vec::new();
    let mut lines = MsgLines::default();
    M::default().visit_fields(&mut lines);
    let mut text = lines.text;
    sections.append(&mut lines.nested);
    let mut written: Vec<&'static str> = Vec::new();
    while let Some((name, body)) = (!sections.is_empty()).then(|| sections.remove(0)) {
        if written.contains(&name) {
            continue;
        }
        written.push(name);
        text.push_str(&"=".repeat(80));
        text.push_str(&format!("\nMSG: {ROS_PACKAGE}/{name}\n{body}"));
    }
    text
}

/// Writes `.msg` lines of the fields it visits; nested types are described in `nested`.
#[derive(Default)]
struct MsgLines {
    text: String,
    nested: Vec<(&'static str, String)>,
}

impl MsgLines {
    fn describe<M: UnitreeMessage>(&mut self) {
        let mut inner = MsgLines::default();
        M::default().visit_fields(&mut inner);
        self.nested.push((M::MSG_NAME, inner.text));
        self.nested.append(&mut inner.nested);
    }
}

impl FieldVisitor for MsgLines {
    fn primitive<P: Primitive>(&mut self, name: &'static str, _: &mut P) {
        self.text.push_str(&format!("{} {name}\n", P::IDL_TYPE));
    }
    fn primitive_array<P: Primitive>(&mut self, name: &'static str, values: &mut [P]) {
        self.text
            .push_str(&format!("{}[{}] {name}\n", P::IDL_TYPE, values.len()));
    }
    fn message<M: UnitreeMessage>(&mut self, name: &'static str, _: &mut M) {
        self.text
            .push_str(&format!("{ROS_PACKAGE}/{} {name}\n", M::MSG_NAME));
        self.describe::<M>();
    }
    fn message_array<M: UnitreeMessage>(&mut self, name: &'static str, values: &mut [M]) {
        self.text.push_str(&format!(
            "{ROS_PACKAGE}/{}[{}] {name}\n",
            M::MSG_NAME,
            values.len()
        ));
        self.describe::<M>();
    }
}
