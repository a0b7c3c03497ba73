//! OMG classic CDR (XCDR1), little-endian, as ROS 2 puts messages on the DDS wire and
//! into bags: [`to_vec`] and [`from_slice`] for the structs of [`crate::io::msgs`].
//!
//! The `cdr-encoding` crate (the one RustDDS and ros2-client use) reads and writes the
//! body: every primitive aligned to its size counted from the start of the body,
//! strings as a `u32` count that includes the NUL, then the bytes and the NUL;
//! sequences as a `u32` count and the elements; fixed arrays with no count; `bool` as
//! one byte. This module adds what the crate leaves to its caller: the 4-byte
//! encapsulation header `00 01 00 00`, the checks that the payload is CDR and holds
//! nothing after the message, and errors that say which field failed and where.
//!
//! Decoding walks structs and sequences itself (the crate reads each value in them),
//! so that an error names its field path, a corrupt sequence count is refused before
//! any allocation, and a string without its NUL is refused (the crate only logs it).
//! ROS 2 messages have no `Option`, maps, enums or Rust `char`; those take the crate's
//! layout unchecked (a `u32` tag or count, a `char` as a `u32`).

use byteorder::LittleEndian;
use cdr_encoding::{CdrDeserializer, CdrSerializer};
use serde::Serialize;
use serde::de::{self, DeserializeSeed, SeqAccess, Visitor};
use std::fmt::Display;

/// The encapsulation header of a little-endian classic CDR payload.
pub const ENCAPSULATION_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
const HEADER_LEN: usize = 4;

/// What went wrong while encoding or decoding CDR.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CdrError {
    /// The payload ended before a value could be read.
    #[error(
        "CDR payload truncated: {what} at byte {offset} runs past the end of the \
         {len}-byte payload ({available} bytes left)"
    )]
    Truncated {
        what: &'static str,
        offset: usize,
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
    /// A serde shape CDR cannot carry.
    #[error("{0} cannot be encoded in ROS 2 CDR")]
    Unsupported(&'static str),
    /// A body over 4 GiB: the crate writes counts with `as u32`, so one of them may
    /// have wrapped; refused rather than written wrong.
    #[error("a {0}-byte message body is more than CDR's u32 counts can address")]
    TooLong(usize),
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
    // A fresh serializer counts from 0, so alignment is counted from the body.
    value
        .serialize(&mut CdrSerializer::<_, LittleEndian>::new(&mut *out))
        .map_err(|e| match e {
            cdr_encoding::Error::SequenceLengthUnknown => {
                CdrError::Unsupported("a sequence of unknown length")
            }
            e => CdrError::Custom(e.to_string()),
        })?;
    let body = out.len() - HEADER_LEN;
    if u32::try_from(body).is_err() {
        return Err(CdrError::TooLong(body));
    }
    Ok(())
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
            available: bytes.len(),
            len: bytes.len(),
        });
    }
    // Bytes 2..4 are options (e.g. a count of final padding bytes); only the
    // representation id in bytes 0..2 decides how the body reads.
    if bytes[..2] != ENCAPSULATION_LE[..2] {
        return Err(CdrError::BadHeader(bytes[..HEADER_LEN].to_vec()));
    }
    let body = &bytes[HEADER_LEN..];
    let mut de = CdrDeserializer::<LittleEndian>::new(body);
    let value = T::deserialize(&mut Reader { de: &mut de, body })?;
    let end = HEADER_LEN + de.bytes_consumed();
    let left = bytes.len() - end;
    if left > 3 {
        return Err(CdrError::TrailingBytes {
            count: left,
            offset: end,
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

/// The crate's deserializer, with heapflow's context and checks around it.
struct Reader<'a, 'de> {
    de: &'a mut CdrDeserializer<'de, LittleEndian>,
    body: &'de [u8],
}

impl Reader<'_, '_> {
    /// Maps a crate error for the value `what` that starts at body offset `start`.
    fn fail(&self, what: &'static str, start: usize, e: cdr_encoding::Error) -> CdrError {
        use cdr_encoding::Error as E;
        // The crate consumes nothing on a failed read: this is where it stopped.
        let stop = self.de.bytes_consumed();
        let invalid = |detail: String| CdrError::Invalid {
            what,
            offset: HEADER_LEN + start,
            detail,
        };
        match e {
            E::Eof => CdrError::Truncated {
                what,
                offset: HEADER_LEN + stop,
                available: self.body.len() - stop,
                len: HEADER_LEN + self.body.len(),
            },
            E::Message(m) => CdrError::Custom(m),
            E::NotSelfDescribingFormat(_) => {
                CdrError::Unsupported("decoding without a known type (CDR is not self-describing)")
            }
            E::BadBoolean(b) => invalid(format!("byte {b}, expected 0 or 1")),
            e => invalid(e.to_string()),
        }
    }

    /// A sequence count, checked against what is left: every ROS 2 element takes at
    /// least one byte, so a larger count is a corrupt payload, reported before any
    /// allocation sized by it.
    fn seq_count(&mut self) -> Result<usize, CdrError> {
        let start = self.de.bytes_consumed();
        let n = <u32 as de::Deserialize>::deserialize(&mut *self.de)
            .map_err(|e| self.fail("sequence count", start, e))? as usize;
        let stop = self.de.bytes_consumed();
        if n > self.body.len() - stop {
            return Err(CdrError::Truncated {
                what: "sequence elements",
                offset: HEADER_LEN + stop,
                available: self.body.len() - stop,
                len: HEADER_LEN + self.body.len(),
            });
        }
        Ok(n)
    }
}

/// Hands a value to the crate's deserializer and maps its error.
macro_rules! by_crate {
    ($($method:ident($($arg:ident: $ty:ty),*) $what:literal;)*) => {$(
        fn $method<V: Visitor<'de>>(self, $($arg: $ty,)* visitor: V) -> Result<V::Value, CdrError> {
            let start = self.de.bytes_consumed();
            de::Deserializer::$method(&mut *self.de, $($arg,)* visitor)
                .map_err(|e| self.fail($what, start, e))
        }
    )*};
}

impl<'de> de::Deserializer<'de> for &mut Reader<'_, 'de> {
    type Error = CdrError;

    by_crate! {
        deserialize_any() "value";
        deserialize_bool() "bool";
        deserialize_i8() "i8";
        deserialize_u8() "u8";
        deserialize_i16() "i16";
        deserialize_u16() "u16";
        deserialize_i32() "i32";
        deserialize_u32() "u32";
        deserialize_i64() "i64";
        deserialize_u64() "u64";
        deserialize_f32() "f32";
        deserialize_f64() "f64";
        deserialize_char() "char";
        deserialize_bytes() "byte sequence";
        deserialize_byte_buf() "byte sequence";
        deserialize_option() "option";
        deserialize_unit() "unit";
        deserialize_unit_struct(name: &'static str) "unit struct";
        deserialize_map() "map";
        deserialize_enum(name: &'static str, variants: &'static [&'static str]) "enum";
        deserialize_identifier() "identifier";
        deserialize_ignored_any() "value";
    }

    fn deserialize_str<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
        let start = self.de.bytes_consumed();
        let text = start.next_multiple_of(4) + 4; // after the aligned count
        let value = de::Deserializer::deserialize_str(&mut *self.de, visitor)
            .map_err(|e| self.fail("string", text, e))?;
        // A zero count (some writers' "") has no NUL; any other string must end in one.
        let end = self.de.bytes_consumed();
        if end > text && self.body[end - 1] != 0 {
            return Err(CdrError::Invalid {
                what: "string",
                offset: HEADER_LEN + text,
                detail: "not NUL-terminated".into(),
            });
        }
        Ok(value)
    }

    fn deserialize_string<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
        self.deserialize_str(visitor)
    }

    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        visitor: V,
    ) -> Result<V::Value, CdrError> {
        visitor.visit_newtype_struct(self)
    }

    fn deserialize_seq<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
        let left = self.seq_count()?;
        visitor.visit_seq(Elements {
            de: self,
            left,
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

    fn is_human_readable(&self) -> bool {
        false
    }
}

/// Sequence elements, tuple members and struct fields: all are values one after the
/// other; struct fields also name themselves in error paths.
struct Elements<'r, 'a, 'de> {
    de: &'r mut Reader<'a, 'de>,
    left: usize,
    index: usize,
    fields: Option<&'static [&'static str]>,
}

impl<'de> SeqAccess<'de> for Elements<'_, '_, 'de> {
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
                && matches!(**source, CdrError::Truncated { what: "string", offset: 16, available: 6, len: 22 })),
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
        assert!(
            matches!(&err, CdrError::At { path, source } if path == "heights"
                && matches!(**source, CdrError::Truncated { what: "sequence elements", .. })),
            "{err:?}"
        );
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
        // The same string with its NUL but an invalid UTF-8 byte.
        bytes[last] = 0;
        bytes[last - 1] = 0xFF;
        let err = from_slice::<Header>(&bytes).unwrap_err();
        assert!(
            matches!(&err, CdrError::At { path, source } if path == "frame_id"
                && matches!(**source, CdrError::Invalid { what: "string", offset: 16, .. })),
            "{err:?}"
        );
        assert!(err.to_string().contains("UTF-8"), "{err}");
        // After a u8 the count is padded to body offset 4, so the text starts at 8.
        let mut bytes = to_vec(&(1u8, "ab".to_string())).unwrap();
        let last = bytes.len() - 1;
        bytes[last] = b'c';
        let err = from_slice::<(u8, String)>(&bytes).unwrap_err();
        assert!(
            matches!(&err, CdrError::At { path, source } if path == "[1]"
                && matches!(**source, CdrError::Invalid { what: "string", offset: 12, .. })),
            "{err:?}"
        );
        let bytes = [0, 1, 0, 0, 2];
        assert_eq!(
            from_slice::<bool>(&bytes).unwrap_err().to_string(),
            "invalid bool at byte 4: byte 2, expected 0 or 1"
        );
    }

    /// A sequence that does not say its length up front.
    struct Unsized;
    impl Serialize for Unsized {
        fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            s.collect_seq((0u8..3).filter(|_| true))
        }
    }

    #[test]
    fn shapes_ros_does_not_have_take_the_crates_layout_or_are_refused() {
        // Not in ROS 2 messages: an Option is a u32 tag, a map a u32 count of pairs.
        let bytes = to_vec(&Some(7u8)).unwrap();
        assert_eq!(bytes, [0, 1, 0, 0, 1, 0, 0, 0, 7]);
        assert_eq!(from_slice::<Option<u8>>(&bytes).unwrap(), Some(7));
        let m: std::collections::BTreeMap<u8, u8> = [(1, 2)].into();
        assert_eq!(to_vec(&m).unwrap(), [0, 1, 0, 0, 1, 0, 0, 0, 1, 2]);
        assert!(matches!(to_vec(&Unsized), Err(CdrError::Unsupported(_))));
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
