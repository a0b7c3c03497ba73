//! OMG classic CDR (XCDR1), little-endian, as ROS 2 puts messages on the DDS wire and
//! into bags: a serde [`to_vec`] and [`from_slice`] for the structs of [`crate::io::msgs`].
//!
//! A payload is the 4-byte encapsulation header `00 01 00 00` (CDR, little-endian,
//! no options) followed by the body. In the body every primitive is aligned to its own
//! size (1, 2, 4 or 8 bytes), counted from the start of the body, not of the payload;
//! that is why an `f64` after a 5-byte string starts at body offset 16, not 12.
//! Strings are a `u32` length that counts the terminating NUL, the bytes, and the NUL.
//! Sequences (`Vec<T>`) are a `u32` count and the elements; fixed arrays (`[T; N]`)
//! have no count. `bool` is one byte. Structs are their fields in order, nothing more:
//! CDR is not self-describing, so field order is the format and the reader must know
//! the type.
//!
//! ROS 2 messages have no optional fields, maps or enums; those serde shapes are
//! rejected with [`CdrError::Unsupported`] instead of being given an invented layout.

use serde::de::{self, DeserializeSeed, SeqAccess, Visitor};
use serde::ser::{self, Serialize};
use std::fmt::Display;

/// The encapsulation header of a little-endian classic CDR payload.
pub const ENCAPSULATION_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
const HEADER_LEN: usize = 4;

/// What went wrong while encoding or decoding CDR.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CdrError {
    /// The payload ended before a value could be read.
    #[error(
        "CDR payload truncated: {what} at byte {offset} needs {needed} bytes, \
         but the {len}-byte payload has {available} left"
    )]
    Truncated {
        what: &'static str,
        offset: usize,
        needed: usize,
        available: usize,
        len: usize,
    },
    /// The first four bytes are not a CDR encapsulation header we can read.
    #[error("not a little-endian classic CDR payload: encapsulation header {0:02x?}")]
    BadHeader(Vec<u8>),
    /// A string is not NUL-terminated, not UTF-8, or a bool is not 0/1.
    #[error("invalid {what} at byte {offset}: {detail}")]
    Invalid {
        what: &'static str,
        offset: usize,
        detail: String,
    },
    /// The payload has more bytes than the type uses (beyond up to 3 bytes of final
    /// padding): almost always a payload of another type.
    #[error("{count} bytes left over after the message ended at byte {offset}")]
    TrailingBytes { count: usize, offset: usize },
    /// A serde shape that ROS 2 messages do not have.
    #[error("{0} cannot be encoded in ROS 2 CDR")]
    Unsupported(&'static str),
    /// A string or sequence longer than a u32 count can say.
    #[error("{0} has {1} elements, more than a CDR u32 count allows")]
    TooLong(&'static str, usize),
    /// An error inside a field or element, with its path, e.g. `header.frame_id`.
    #[error("in {path}: {source}")]
    At { path: String, source: Box<CdrError> },
    /// A message from a `Serialize`/`Deserialize` implementation.
    #[error("{0}")]
    Custom(String),
}

impl CdrError {
    /// Prefixes the path of the field or element (`name` or `[i]`) the error came from.
    fn within(self, segment: &str) -> CdrError {
        match self {
            CdrError::At { path, source } => {
                let sep = if path.starts_with('[') { "" } else { "." };
                CdrError::At {
                    path: format!("{segment}{sep}{path}"),
                    source,
                }
            }
            other => CdrError::At {
                path: segment.to_string(),
                source: Box::new(other),
            },
        }
    }
}

impl ser::Error for CdrError {
    fn custom<T: Display>(msg: T) -> Self {
        CdrError::Custom(msg.to_string())
    }
}

impl de::Error for CdrError {
    fn custom<T: Display>(msg: T) -> Self {
        CdrError::Custom(msg.to_string())
    }
}

/// Encodes `value` as a CDR payload, encapsulation header included.
pub fn to_vec<T: Serialize + ?Sized>(value: &T) -> Result<Vec<u8>, CdrError> {
    let mut out = Vec::with_capacity(256);
    to_vec_into(value, &mut out)?;
    Ok(out)
}

/// Like [`to_vec`], but into `out` (cleared first), so a caller that writes many
/// messages reuses one buffer instead of allocating per message.
pub fn to_vec_into<T: Serialize + ?Sized>(value: &T, out: &mut Vec<u8>) -> Result<(), CdrError> {
    out.clear();
    out.extend_from_slice(&ENCAPSULATION_LE);
    value.serialize(&mut Serializer { out })
}

/// Decodes a CDR payload (encapsulation header included) into a `T`.
///
/// Checks the header, reports where the payload ran short, and rejects payloads with
/// more than 3 bytes left over (some DDS implementations pad the body to a multiple
/// of 4; more than that means the bytes belong to another type).
pub fn from_slice<'de, T: de::Deserialize<'de>>(bytes: &'de [u8]) -> Result<T, CdrError> {
    if bytes.len() < HEADER_LEN {
        return Err(CdrError::Truncated {
            what: "encapsulation header",
            offset: 0,
            needed: HEADER_LEN,
            available: bytes.len(),
            len: bytes.len(),
        });
    }
    // Bytes 2..4 are options (e.g. a count of final padding bytes); only the
    // representation id in bytes 0..2 decides how the body reads.
    if bytes[..2] != ENCAPSULATION_LE[..2] {
        return Err(CdrError::BadHeader(bytes[..HEADER_LEN].to_vec()));
    }
    let mut d = Deserializer {
        buf: bytes,
        pos: HEADER_LEN,
    };
    let value = T::deserialize(&mut d)?;
    let left = bytes.len() - d.pos;
    if left > 3 {
        return Err(CdrError::TrailingBytes {
            count: left,
            offset: d.pos,
        });
    }
    Ok(value)
}

/// `#[serde(with = "crate::io::cdr::bytes")]` for `Vec<u8>` fields (`uint8[]`): the same
/// CDR bytes as the default, but written and read as one block instead of a serde
/// call per byte.
pub mod bytes {
    use serde::Serializer;
    use serde::de::{Deserializer, SeqAccess, Visitor};
    use std::fmt;

    pub fn serialize<S: Serializer>(v: &[u8], s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(v)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u8>, D::Error> {
        struct BytesVisitor;
        impl<'de> Visitor<'de> for BytesVisitor {
            type Value = Vec<u8>;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a byte sequence")
            }
            fn visit_bytes<E>(self, v: &[u8]) -> Result<Vec<u8>, E> {
                Ok(v.to_vec())
            }
            fn visit_byte_buf<E>(self, v: Vec<u8>) -> Result<Vec<u8>, E> {
                Ok(v)
            }
            // Self-describing formats (JSON) hand bytes over as a sequence of numbers.
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<u8>, A::Error> {
                let mut v = Vec::with_capacity(seq.size_hint().unwrap_or(0).min(1 << 20));
                while let Some(b) = seq.next_element()? {
                    v.push(b);
                }
                Ok(v)
            }
        }
        d.deserialize_byte_buf(BytesVisitor)
    }
}

struct Serializer<'a> {
    out: &'a mut Vec<u8>,
}

impl Serializer<'_> {
    fn align(&mut self, size: usize) {
        let pos = self.out.len() - HEADER_LEN;
        let pad = (size - pos % size) % size;
        self.out.resize(self.out.len() + pad, 0);
    }

    fn count(&mut self, what: &'static str, n: usize) -> Result<(), CdrError> {
        let n = u32::try_from(n).map_err(|_| CdrError::TooLong(what, n))?;
        self.align(4);
        self.out.extend_from_slice(&n.to_le_bytes());
        Ok(())
    }
}

macro_rules! ser_primitive {
    ($fn:ident, $t:ty) => {
        fn $fn(self, v: $t) -> Result<(), CdrError> {
            self.align(std::mem::size_of::<$t>());
            self.out.extend_from_slice(&v.to_le_bytes());
            Ok(())
        }
    };
}

impl ser::Serializer for &mut Serializer<'_> {
    type Ok = ();
    type Error = CdrError;
    type SerializeSeq = Self;
    type SerializeTuple = Self;
    type SerializeTupleStruct = Self;
    type SerializeTupleVariant = ser::Impossible<(), CdrError>;
    type SerializeMap = ser::Impossible<(), CdrError>;
    type SerializeStruct = Self;
    type SerializeStructVariant = ser::Impossible<(), CdrError>;

    fn serialize_bool(self, v: bool) -> Result<(), CdrError> {
        self.out.push(u8::from(v));
        Ok(())
    }
    ser_primitive!(serialize_i8, i8);
    ser_primitive!(serialize_u8, u8);
    ser_primitive!(serialize_i16, i16);
    ser_primitive!(serialize_u16, u16);
    ser_primitive!(serialize_i32, i32);
    ser_primitive!(serialize_u32, u32);
    ser_primitive!(serialize_i64, i64);
    ser_primitive!(serialize_u64, u64);
    ser_primitive!(serialize_f32, f32);
    ser_primitive!(serialize_f64, f64);

    fn serialize_char(self, v: char) -> Result<(), CdrError> {
        // ROS 2 `char` is one byte.
        let b = u8::try_from(v).map_err(|_| CdrError::Unsupported("a char above U+00FF"))?;
        self.serialize_u8(b)
    }

    fn serialize_str(self, v: &str) -> Result<(), CdrError> {
        self.count("string", v.len() + 1)?;
        self.out.extend_from_slice(v.as_bytes());
        self.out.push(0);
        Ok(())
    }

    fn serialize_bytes(self, v: &[u8]) -> Result<(), CdrError> {
        self.count("byte sequence", v.len())?;
        self.out.extend_from_slice(v);
        Ok(())
    }

    fn serialize_none(self) -> Result<(), CdrError> {
        Err(CdrError::Unsupported("an Option"))
    }
    fn serialize_some<T: Serialize + ?Sized>(self, _: &T) -> Result<(), CdrError> {
        Err(CdrError::Unsupported("an Option"))
    }
    fn serialize_unit(self) -> Result<(), CdrError> {
        Ok(())
    }
    fn serialize_unit_struct(self, _: &'static str) -> Result<(), CdrError> {
        Ok(())
    }
    fn serialize_unit_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
    ) -> Result<(), CdrError> {
        Err(CdrError::Unsupported("an enum"))
    }
    fn serialize_newtype_struct<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        value: &T,
    ) -> Result<(), CdrError> {
        value.serialize(self)
    }
    fn serialize_newtype_variant<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: &T,
    ) -> Result<(), CdrError> {
        Err(CdrError::Unsupported("an enum"))
    }
    fn serialize_seq(self, len: Option<usize>) -> Result<Self, CdrError> {
        let len = len.ok_or(CdrError::Unsupported("a sequence of unknown length"))?;
        self.count("sequence", len)?;
        // At least one byte per element; saves most regrowth for numeric arrays.
        self.out.reserve(len);
        Ok(self)
    }
    fn serialize_tuple(self, _: usize) -> Result<Self, CdrError> {
        Ok(self)
    }
    fn serialize_tuple_struct(self, _: &'static str, _: usize) -> Result<Self, CdrError> {
        Ok(self)
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeTupleVariant, CdrError> {
        Err(CdrError::Unsupported("an enum"))
    }
    fn serialize_map(self, _: Option<usize>) -> Result<Self::SerializeMap, CdrError> {
        Err(CdrError::Unsupported("a map"))
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> Result<Self, CdrError> {
        Ok(self)
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeStructVariant, CdrError> {
        Err(CdrError::Unsupported("an enum"))
    }
    fn is_human_readable(&self) -> bool {
        false
    }
}

impl ser::SerializeSeq for &mut Serializer<'_> {
    type Ok = ();
    type Error = CdrError;
    fn serialize_element<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), CdrError> {
        value.serialize(&mut **self)
    }
    fn end(self) -> Result<(), CdrError> {
        Ok(())
    }
}

impl ser::SerializeTuple for &mut Serializer<'_> {
    type Ok = ();
    type Error = CdrError;
    fn serialize_element<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), CdrError> {
        value.serialize(&mut **self)
    }
    fn end(self) -> Result<(), CdrError> {
        Ok(())
    }
}

impl ser::SerializeTupleStruct for &mut Serializer<'_> {
    type Ok = ();
    type Error = CdrError;
    fn serialize_field<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), CdrError> {
        value.serialize(&mut **self)
    }
    fn end(self) -> Result<(), CdrError> {
        Ok(())
    }
}

impl ser::SerializeStruct for &mut Serializer<'_> {
    type Ok = ();
    type Error = CdrError;
    fn serialize_field<T: Serialize + ?Sized>(
        &mut self,
        key: &'static str,
        value: &T,
    ) -> Result<(), CdrError> {
        value.serialize(&mut **self).map_err(|e| e.within(key))
    }
    fn end(self) -> Result<(), CdrError> {
        Ok(())
    }
}

struct Deserializer<'de> {
    buf: &'de [u8],
    /// Absolute position in `buf`; the body (and alignment) starts at HEADER_LEN.
    pos: usize,
}

impl<'de> Deserializer<'de> {
    fn take(&mut self, n: usize, what: &'static str) -> Result<&'de [u8], CdrError> {
        let available = self.buf.len() - self.pos;
        if n > available {
            return Err(CdrError::Truncated {
                what,
                offset: self.pos,
                needed: n,
                available,
                len: self.buf.len(),
            });
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn align(&mut self, size: usize, what: &'static str) -> Result<(), CdrError> {
        let rel = self.pos - HEADER_LEN;
        let pad = (size - rel % size) % size;
        self.take(pad, what).map(|_| ())
    }

    fn primitive<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], CdrError> {
        self.align(N, what)?;
        let s = self.take(N, what)?;
        Ok(s.try_into().expect("take returned N bytes"))
    }

    fn count(&mut self, what: &'static str) -> Result<usize, CdrError> {
        Ok(u32::from_le_bytes(self.primitive::<4>(what)?) as usize)
    }

    /// A sequence count, checked against what is left: every ROS 2 element takes at
    /// least one byte, so a larger count is a corrupt payload, reported before any
    /// allocation sized by it.
    fn seq_count(&mut self, what: &'static str) -> Result<usize, CdrError> {
        let offset = self.pos;
        let n = self.count(what)?;
        let available = self.buf.len() - self.pos;
        if n > available {
            return Err(CdrError::Truncated {
                what: "sequence elements",
                offset,
                needed: n,
                available,
                len: self.buf.len(),
            });
        }
        Ok(n)
    }
}

macro_rules! de_primitive {
    ($fn:ident, $visit:ident, $t:ty) => {
        fn $fn<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
            let b = self.primitive::<{ std::mem::size_of::<$t>() }>(stringify!($t))?;
            visitor.$visit(<$t>::from_le_bytes(b))
        }
    };
}

impl<'de> de::Deserializer<'de> for &mut Deserializer<'de> {
    type Error = CdrError;

    fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, CdrError> {
        Err(CdrError::Unsupported(
            "decoding without a known type (CDR is not self-describing)",
        ))
    }

    fn deserialize_bool<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
        let offset = self.pos;
        match self.take(1, "bool")?[0] {
            0 => visitor.visit_bool(false),
            1 => visitor.visit_bool(true),
            b => Err(CdrError::Invalid {
                what: "bool",
                offset,
                detail: format!("byte {b}, expected 0 or 1"),
            }),
        }
    }

    de_primitive!(deserialize_i8, visit_i8, i8);
    de_primitive!(deserialize_u8, visit_u8, u8);
    de_primitive!(deserialize_i16, visit_i16, i16);
    de_primitive!(deserialize_u16, visit_u16, u16);
    de_primitive!(deserialize_i32, visit_i32, i32);
    de_primitive!(deserialize_u32, visit_u32, u32);
    de_primitive!(deserialize_i64, visit_i64, i64);
    de_primitive!(deserialize_u64, visit_u64, u64);
    de_primitive!(deserialize_f32, visit_f32, f32);
    de_primitive!(deserialize_f64, visit_f64, f64);

    fn deserialize_char<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
        let b = self.take(1, "char")?[0];
        visitor.visit_char(char::from(b))
    }

    fn deserialize_str<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
        let n = self.count("string length")?;
        if n == 0 {
            // Not valid CDR (the NUL is always counted), but some writers emit it for "".
            return visitor.visit_borrowed_str("");
        }
        let offset = self.pos;
        let s = self.take(n, "string bytes")?;
        let (text, nul) = s.split_at(n - 1);
        if nul != [0] {
            return Err(CdrError::Invalid {
                what: "string",
                offset,
                detail: "not NUL-terminated".into(),
            });
        }
        let text = std::str::from_utf8(text).map_err(|e| CdrError::Invalid {
            what: "string",
            offset,
            detail: e.to_string(),
        })?;
        visitor.visit_borrowed_str(text)
    }

    fn deserialize_string<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
        self.deserialize_str(visitor)
    }

    fn deserialize_bytes<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
        let n = self.count("byte sequence count")?;
        visitor.visit_borrowed_bytes(self.take(n, "byte sequence")?)
    }

    fn deserialize_byte_buf<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
        self.deserialize_bytes(visitor)
    }

    fn deserialize_option<V: Visitor<'de>>(self, _: V) -> Result<V::Value, CdrError> {
        Err(CdrError::Unsupported("an Option"))
    }

    fn deserialize_unit<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
        visitor.visit_unit()
    }

    fn deserialize_unit_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        visitor: V,
    ) -> Result<V::Value, CdrError> {
        visitor.visit_unit()
    }

    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        visitor: V,
    ) -> Result<V::Value, CdrError> {
        visitor.visit_newtype_struct(self)
    }

    fn deserialize_seq<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
        let n = self.seq_count("sequence count")?;
        visitor.visit_seq(Elements {
            de: self,
            left: n,
            index: 0,
            fields: None,
        })
    }

    fn deserialize_tuple<V: Visitor<'de>>(
        self,
        len: usize,
        visitor: V,
    ) -> Result<V::Value, CdrError> {
        visitor.visit_seq(Elements {
            de: self,
            left: len,
            index: 0,
            fields: None,
        })
    }

    fn deserialize_tuple_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        len: usize,
        visitor: V,
    ) -> Result<V::Value, CdrError> {
        self.deserialize_tuple(len, visitor)
    }

    fn deserialize_map<V: Visitor<'de>>(self, _: V) -> Result<V::Value, CdrError> {
        Err(CdrError::Unsupported("a map"))
    }

    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        fields: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, CdrError> {
        visitor.visit_seq(Elements {
            de: self,
            left: fields.len(),
            index: 0,
            fields: Some(fields),
        })
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _: &'static str,
        _: &'static [&'static str],
        _: V,
    ) -> Result<V::Value, CdrError> {
        Err(CdrError::Unsupported("an enum"))
    }

    fn deserialize_identifier<V: Visitor<'de>>(self, _: V) -> Result<V::Value, CdrError> {
        Err(CdrError::Unsupported("a field name (CDR carries none)"))
    }

    fn deserialize_ignored_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, CdrError> {
        Err(CdrError::Unsupported(
            "skipping a value (CDR is not self-describing)",
        ))
    }

    fn is_human_readable(&self) -> bool {
        false
    }
}

/// Sequence elements, tuple members and struct fields: all are values one after the
/// other; struct fields also name themselves in error paths.
struct Elements<'a, 'de> {
    de: &'a mut Deserializer<'de>,
    left: usize,
    index: usize,
    fields: Option<&'static [&'static str]>,
}

impl<'de> SeqAccess<'de> for Elements<'_, 'de> {
    type Error = CdrError;

    fn next_element_seed<T: DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> Result<Option<T::Value>, CdrError> {
        if self.left == 0 {
            return Ok(None);
        }
        self.left -= 1;
        let index = self.index;
        self.index += 1;
        seed.deserialize(&mut *self.de)
            .map(Some)
            .map_err(|e| match self.fields {
                Some(names) => e.within(names[index]),
                None => e.within(&format!("[{index}]")),
            })
    }

    fn size_hint(&self) -> Option<usize> {
        Some(self.left)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::msgs::{Header, PointCloud2, ProfileScan, Time, VibrationState};
    use serde::{Deserialize, Serialize};

    fn header(sec: i32, nanosec: u32, frame: &str) -> Header {
        Header {
            stamp: Time { sec, nanosec },
            frame_id: frame.into(),
        }
    }

    #[test]
    fn header_layout_is_stamp_then_counted_nul_terminated_string() {
        let bytes = to_vec(&header(3, 20_000_000, "profiler")).unwrap();
        let mut expected = vec![0x00, 0x01, 0x00, 0x00];
        expected.extend_from_slice(&3i32.to_le_bytes());
        expected.extend_from_slice(&20_000_000u32.to_le_bytes());
        expected.extend_from_slice(&9u32.to_le_bytes());
        expected.extend_from_slice(b"profiler\0");
        assert_eq!(bytes, expected);
        assert_eq!(
            from_slice::<Header>(&bytes).unwrap(),
            header(3, 20_000_000, "profiler")
        );
    }

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct StrThenF64 {
        s: String,
        x: f64,
        b: bool,
        y: u16,
        arr: [u8; 3],
        v: Vec<i64>,
    }

    #[test]
    fn alignment_counts_from_the_body_not_the_payload() {
        let v = StrThenF64 {
            s: "abcd".into(),
            x: 1.5,
            b: true,
            y: 0xBEEF,
            arr: [7, 8, 9],
            v: vec![-1],
        };
        let bytes = to_vec(&v).unwrap();
        let body = &bytes[4..];
        // string: count at 0..4, "abcd\0" at 4..9; f64 aligned to 8 -> 16..24.
        assert_eq!(&body[0..4], &5u32.to_le_bytes());
        assert_eq!(&body[4..9], b"abcd\0");
        assert_eq!(&body[9..16], &[0u8; 7]);
        assert_eq!(&body[16..24], &1.5f64.to_le_bytes());
        // bool at 24, u16 aligned to 26, fixed array (no count) 28..31.
        assert_eq!(body[24], 1);
        assert_eq!(body[25], 0);
        assert_eq!(&body[26..28], &0xBEEFu16.to_le_bytes());
        assert_eq!(&body[28..31], &[7, 8, 9]);
        // sequence count aligned to 4 at 32, element aligned to 8 at 40.
        assert_eq!(&body[32..36], &1u32.to_le_bytes());
        assert_eq!(&body[36..40], &[0u8; 4]);
        assert_eq!(&body[40..48], &(-1i64).to_le_bytes());
        assert_eq!(body.len(), 48);
        assert_eq!(from_slice::<StrThenF64>(&bytes).unwrap(), v);
    }

    #[test]
    fn empty_string_is_a_lone_nul() {
        let bytes = to_vec(&header(0, 0, "")).unwrap();
        assert_eq!(&bytes[12..], &[1, 0, 0, 0, 0]);
        // Some writers put a zero count for "": accept it.
        let mut lenient = bytes[..12].to_vec();
        lenient.extend_from_slice(&[0, 0, 0, 0]);
        assert_eq!(from_slice::<Header>(&lenient).unwrap().frame_id, "");
    }

    #[test]
    fn profile_scan_round_trips_with_nan_bit_exact() {
        let heights: Vec<f32> = (0..800)
            .map(|i| {
                if i % 97 == 5 {
                    f32::NAN
                } else {
                    i as f32 * 1e-4
                }
            })
            .collect();
        let scan = ProfileScan {
            header: header(1, 5, "profiler"),
            x_min: 0.0,
            x_increment: 50e-6,
            scan_time: 0.02,
            time_increment: 0.0,
            z_min: -0.01,
            z_max: 0.05,
            intensities: ProfileScan::return_intensities(&heights),
            heights,
        };
        let bytes = to_vec(&scan).unwrap();
        // stamp 8 + "profiler" 4+9 -> 21, pad to 24, 6 floats -> 48,
        // count + 800 floats -> 3252, count + 800 floats -> 6456 body bytes.
        assert_eq!(bytes.len(), 4 + 6456);
        let back: ProfileScan = from_slice(&bytes).unwrap();
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back.heights), bits(&scan.heights));
        assert_eq!(back.intensities, scan.intensities);
        assert_eq!(back.header, scan.header);
        assert_eq!(back.x_increment, 50e-6);
    }

    #[test]
    fn vibration_state_layout_pads_before_the_first_f64() {
        let v = VibrationState {
            header: header(0, 0, "base"),
            t: -1.0,
            grains_on_disk: 10,
            grains_removed: 2,
            ..Default::default()
        };
        let bytes = to_vec(&v).unwrap();
        // stamp 8 + "base" 4+5 = 17 -> t at 24; 9 f64 -> 96; two u32 -> 104.
        assert_eq!(bytes.len() - 4, 104);
        assert_eq!(&bytes[4 + 24..4 + 32], &(-1.0f64).to_le_bytes());
        assert_eq!(from_slice::<VibrationState>(&bytes).unwrap(), v);
    }

    #[test]
    fn point_cloud_bytes_are_one_counted_block() {
        let cloud = crate::io::msgs::grains_cloud(
            header(0, 1, "world"),
            &[crate::io::msgs::GrainPoint {
                x: 1.0,
                id: 3,
                ..Default::default()
            }],
        );
        let bytes = to_vec(&cloud).unwrap();
        let back: PointCloud2 = from_slice(&bytes).unwrap();
        assert_eq!(back, cloud);
        // The data block is its count followed by the 32 bytes, then is_dense.
        let tail = &bytes[bytes.len() - 37..];
        assert_eq!(&tail[..4], &32u32.to_le_bytes());
        assert_eq!(&tail[4..36], &cloud.data[..]);
        assert_eq!(tail[36], 1);
    }

    #[test]
    fn truncation_says_what_and_where() {
        let bytes = to_vec(&header(1, 2, "profiler")).unwrap();
        let err = from_slice::<Header>(&bytes[..bytes.len() - 3]).unwrap_err();
        assert!(
            matches!(&err, CdrError::At { path, source } if path == "frame_id"
                && matches!(**source, CdrError::Truncated { what: "string bytes", offset: 16, needed: 9, available: 6, .. })),
            "{err:?}"
        );
        let msg = err.to_string();
        assert!(
            msg.contains("frame_id") && msg.contains("truncated"),
            "{msg}"
        );

        let err = from_slice::<Header>(&bytes[..6]).unwrap_err();
        assert!(
            err.to_string()
                .starts_with("in stamp.sec: CDR payload truncated"),
            "{err}"
        );
        assert!(matches!(
            from_slice::<Header>(&[0, 1]),
            Err(CdrError::Truncated { .. })
        ));
    }

    #[test]
    fn nested_sequence_errors_name_the_element() {
        let cloud = crate::io::msgs::grains_cloud(header(0, 0, "w"), &[]);
        let bytes = to_vec(&cloud).unwrap();
        // Cut inside the 3rd point field's name.
        let cut = 4 + 8 + 4 + 2 + 2 + 4 + 4 + (4 + 2 + 2 + 4 + 1 + 3 + 4) * 2 + 6;
        let err = from_slice::<PointCloud2>(&bytes[..cut]).unwrap_err();
        assert!(err.to_string().starts_with("in fields[2].name:"), "{err}");
    }

    #[test]
    fn huge_sequence_count_is_rejected_before_allocating() {
        let mut bytes = to_vec(&ProfileScan::default()).unwrap();
        let at = bytes.len() - 8; // heights count
        bytes[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        let err = from_slice::<ProfileScan>(&bytes).unwrap_err();
        assert!(err.to_string().contains("heights"), "{err}");
    }

    #[test]
    fn header_and_trailing_bytes_are_checked() {
        let mut bytes = to_vec(&header(0, 0, "x")).unwrap();
        bytes[1] = 0x00; // big-endian CDR
        assert!(matches!(
            from_slice::<Header>(&bytes),
            Err(CdrError::BadHeader(_))
        ));
        let mut bytes = to_vec(&header(0, 0, "x")).unwrap();
        bytes[3] = 0x02; // options: two bytes of padding follow
        bytes.extend_from_slice(&[0, 0]);
        assert!(from_slice::<Header>(&bytes).is_ok());
        bytes.extend_from_slice(&[0, 0]);
        assert!(matches!(
            from_slice::<Header>(&bytes),
            Err(CdrError::TrailingBytes { count: 4, .. })
        ));
    }

    #[test]
    fn invalid_values_are_reported() {
        let mut bytes = to_vec(&header(0, 0, "ab")).unwrap();
        let last = bytes.len() - 1;
        bytes[last] = b'c';
        assert!(matches!(
            from_slice::<Header>(&bytes),
            Err(CdrError::At { .. })
        ));
        assert!(
            from_slice::<Header>(&bytes)
                .unwrap_err()
                .to_string()
                .contains("NUL")
        );
        let bytes = [0, 1, 0, 0, 2];
        assert!(
            from_slice::<bool>(&bytes)
                .unwrap_err()
                .to_string()
                .contains("expected 0 or 1")
        );
    }

    #[test]
    fn shapes_ros_does_not_have_are_refused() {
        assert!(matches!(to_vec(&Some(1u8)), Err(CdrError::Unsupported(_))));
        let m: std::collections::BTreeMap<u8, u8> = [(1, 2)].into();
        assert!(matches!(to_vec(&m), Err(CdrError::Unsupported(_))));
        assert!(matches!(
            from_slice::<serde_json::Value>(&[0, 1, 0, 0, 1]),
            Err(CdrError::Unsupported(_))
        ));
    }

    #[test]
    fn buffer_reuse_gives_the_same_bytes() {
        let mut buf = vec![9u8; 100];
        to_vec_into(&header(5, 6, "a"), &mut buf).unwrap();
        assert_eq!(buf, to_vec(&header(5, 6, "a")).unwrap());
    }
}
