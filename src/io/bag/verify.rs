//! Integrity of an MCAP file before anything in it is trusted: every record length is
//! checked against what remains, and the CRCs its writer stored (each chunk's, the data
//! section's, the summary's) are recomputed, so that a damaged bag is refused with the
//! byte offset of the damage instead of being read as other data, and no length from
//! the file sizes an allocation unchecked. For `bag repair`, [`salvage`] cuts the
//! chunks that fail these checks out of a file and says what they held.

use super::{BagError, io_err};
use std::path::Path;

const MAGIC_LEN: usize = 8;
/// opcode u8 + length u64.
const HEAD_LEN: usize = 9;
const OP_FOOTER: u8 = 0x02;
const OP_CHUNK: u8 = 0x06;
const OP_MESSAGE_INDEX: u8 = 0x07;
const OP_DATA_END: u8 = 0x0F;

/// Walks the records of the MCAP file `data`: lengths against what remains, each
/// chunk decompressed and its records walked, and every non-zero CRC compared. A file
/// without the magic at both ends (not MCAP, or its writer was killed) is walked as far
/// as its records are complete; what follows is left to the reader to judge.
pub(super) fn check(path: &Path, data: &[u8]) -> Result<(), BagError> {
    if data.len() < MAGIC_LEN || !data.starts_with(mcap::MAGIC) {
        return Ok(());
    }
    let finalized = data.len() >= 2 * MAGIC_LEN && data.ends_with(mcap::MAGIC);
    let damaged = |offset: usize, what: &'static str, detail: String| BagError::Damaged {
        path: path.to_path_buf(),
        offset: offset as u64,
        what,
        detail,
    };
    let mut zstd = zstd::bulk::Decompressor::new().map_err(io_err(path))?;
    // [bytes] where the summary section starts (just after the Data End record).
    let mut summary_start = None;
    let mut pos = MAGIC_LEN;
    loop {
        let Some(head) = data.get(pos..pos + HEAD_LEN) else {
            if finalized {
                return Err(damaged(
                    pos,
                    "record",
                    "the file ends before its footer".into(),
                ));
            }
            return Ok(());
        };
        let opcode = head[0];
        let len = u64::from_le_bytes(head[1..].try_into().expect("8 bytes"));
        let remain = data.len() - pos - HEAD_LEN;
        if len > remain as u64 {
            if finalized {
                return Err(damaged(
                    pos,
                    record_name(opcode),
                    format!(
                        "its opcode {opcode:#04x} record claims {len} bytes but only {remain} remain in \
                         the file"
                    ),
                ));
            }
            return Ok(());
        }
        let end = pos + HEAD_LEN + len as usize;
        let body = &data[pos + HEAD_LEN..end];
        check_fields(opcode, body).map_err(|d| damaged(pos, record_name(opcode), d))?;
        match opcode {
            OP_CHUNK => check_chunk(&mut zstd, body).map_err(|d| damaged(pos, "chunk", d))?,
            OP_DATA_END => {
                let saved = read_u32(body, 0).map_err(|d| damaged(pos, "data end record", d))?;
                let computed = crc32fast::hash(&data[..pos]);
                if saved != 0 && saved != computed {
                    return Err(damaged(
                        pos,
                        "data section",
                        format!(
                            "its CRC is {computed:08X}, the file says {saved:08X}: a byte before \
                             offset {pos} was changed"
                        ),
                    ));
                }
                summary_start = Some(end);
            }
            OP_FOOTER => {
                let saved = read_u32(body, 16).map_err(|d| damaged(pos, "footer", d))?;
                if let Some(start) = summary_start.filter(|_| saved != 0) {
                    let computed = crc32fast::hash(&data[start..pos + HEAD_LEN + 16]);
                    if saved != computed {
                        return Err(damaged(
                            start,
                            "summary section",
                            format!("its CRC is {computed:08X}, the footer says {saved:08X}"),
                        ));
                    }
                }
                return Ok(());
            }
            _ => {}
        }
        pos = end;
    }
}

/// A chunk that failed its checks and was cut out of a file by `heapflow bag repair`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DroppedChunk {
    /// [bytes] where the chunk record starts in the file.
    pub offset: u64,
    /// [1] messages the chunk held, from the message index records its writer put after
    /// it (outside the damaged bytes); None when it had none (written without indexes).
    pub messages: Option<u64>,
    /// [ns] earliest and latest log time in those indexes.
    pub span_ns: Option<(u64, u64)>,
    /// What is wrong with it.
    pub reason: String,
}

/// `, log time LO s to HI s` for a span of log times [ns], nothing without one.
pub(super) fn write_span(
    f: &mut std::fmt::Formatter<'_>,
    span_ns: Option<(u64, u64)>,
) -> std::fmt::Result {
    match span_ns {
        Some((lo, hi)) => write!(
            f,
            ", log time {:.3} s to {:.3} s",
            lo as f64 * 1e-9,
            hi as f64 * 1e-9
        ),
        None => Ok(()),
    }
}

/// Widens `span` [ns] to take in the log time `t` [ns].
pub(super) fn widen_span(span: Option<(u64, u64)>, t: u64) -> (u64, u64) {
    span.map_or((t, t), |(lo, hi)| (lo.min(t), hi.max(t)))
}

impl std::fmt::Display for DroppedChunk {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "dropped the damaged chunk at byte {}", self.offset)?;
        match self.messages {
            Some(n) => write!(f, " ({n} messages")?,
            None => write!(f, " (its message count is unknown: no message index")?,
        }
        write_span(f, self.span_ns)?;
        write!(f, "): {}", self.reason)
    }
}

/// What [`salvage`] kept of a file.
pub(super) struct Salvaged {
    /// The file without its damaged chunks and their message indexes, and without its
    /// summary: it ends where its data section ended or its complete records did.
    pub data: Vec<u8>,
    /// The chunks cut out, in file order.
    pub dropped: Vec<DroppedChunk>,
    /// Whether the file had a Data End record (it was finalized, not killed).
    pub finalized: bool,
    /// [bytes] where in the original file the copied records stopped being complete
    /// (the file's length when they all were).
    pub complete_bytes: u64,
}

/// Walks the records of the MCAP file `data` as [`check`] does, cutting out every chunk
/// that fails [`check_chunk`] together with the message index records that follow it
/// (they index the dropped chunk). None when no chunk fails (the file is then read as
/// it is) or when `data` is not MCAP.
pub(super) fn salvage(data: &[u8]) -> Option<Salvaged> {
    if data.len() < MAGIC_LEN || !data.starts_with(mcap::MAGIC) {
        return None;
    }
    let mut zstd = zstd::bulk::Decompressor::new().ok()?;
    let mut out = data[..MAGIC_LEN].to_vec();
    let mut dropped: Vec<DroppedChunk> = Vec::new();
    // Whether the message indexes being walked follow a dropped chunk.
    let mut after_dropped = false;
    let mut finalized = false;
    let mut pos = MAGIC_LEN;
    let complete = loop {
        let Some(head) = data.get(pos..pos + HEAD_LEN) else {
            break pos;
        };
        let opcode = head[0];
        let len = u64::from_le_bytes(head[1..].try_into().expect("8 bytes"));
        if len > (data.len() - pos - HEAD_LEN) as u64 {
            break pos;
        }
        let end = pos + HEAD_LEN + len as usize;
        let body = &data[pos + HEAD_LEN..end];
        match opcode {
            OP_DATA_END => {
                finalized = true;
                break data.len();
            }
            OP_CHUNK => match check_chunk(&mut zstd, body) {
                Ok(()) => {
                    after_dropped = false;
                    out.extend_from_slice(&data[pos..end]);
                }
                Err(reason) => {
                    after_dropped = true;
                    dropped.push(DroppedChunk {
                        offset: pos as u64,
                        messages: None,
                        span_ns: None,
                        reason,
                    });
                }
            },
            OP_MESSAGE_INDEX if after_dropped => {
                let d = dropped.last_mut().expect("after a dropped chunk");
                // channel_id u16, then entries (u32 byte length) of log_time u64, offset u64.
                let entries = read_u32(body, 2)
                    .ok()
                    .and_then(|n| body.get(6..6 + n as usize));
                for e in entries.unwrap_or_default().chunks_exact(16) {
                    let t = u64::from_le_bytes(e[..8].try_into().expect("8 bytes"));
                    *d.messages.get_or_insert(0) += 1;
                    d.span_ns = Some(widen_span(d.span_ns, t));
                }
            }
            _ => {
                after_dropped = false;
                out.extend_from_slice(&data[pos..end]);
            }
        }
        pos = end;
    };
    if dropped.is_empty() {
        return None;
    }
    // A killed writer's torn tail goes along, for the reader to skip and report.
    if !finalized {
        out.extend_from_slice(&data[complete..]);
    }
    Some(Salvaged {
        data: out,
        dropped,
        finalized,
        complete_bytes: complete as u64,
    })
}

/// Checks one chunk record's body: its header fields against its length, its records
/// decompressed (into no more than the header says, allocated fallibly), their CRC and
/// their lengths. The error says what is wrong.
fn check_chunk(zstd: &mut zstd::bulk::Decompressor<'_>, body: &[u8]) -> Result<(), String> {
    // message_start_time u64, message_end_time u64, uncompressed_size u64,
    // uncompressed_crc u32, compression (u32 length + text), records (u64 length + bytes).
    let uncompressed_size = read_u64(body, 16)?;
    let saved_crc = read_u32(body, 24)?;
    let name_len = read_u32(body, 28)? as usize;
    let name = body
        .get(32..32usize.saturating_add(name_len))
        .ok_or_else(|| format!("its compression name claims {name_len} bytes, past its end"))?;
    let at = 32 + name_len;
    let records_len = read_u64(body, at)?;
    let records = body
        .get(at + 8..)
        .filter(|r| r.len() as u64 == records_len)
        .ok_or_else(|| {
            format!(
                "it claims {records_len} bytes of records, it holds {}",
                body.len().saturating_sub(at + 8)
            )
        })?;
    let unpacked;
    let records = match name {
        b"" => records,
        b"zstd" => {
            let size = usize::try_from(uncompressed_size).unwrap_or(usize::MAX);
            let mut out = Vec::new();
            out.try_reserve_exact(size).map_err(|_| {
                format!(
                    "it claims {uncompressed_size} bytes uncompressed, more than can be allocated"
                )
            })?;
            zstd.decompress_to_buffer(records, &mut out)
                .map_err(|e| format!("its zstd data does not decompress: {e}"))?;
            unpacked = out;
            &unpacked[..]
        }
        // Other compressions: the reader says it does not support them.
        _ => return Ok(()),
    };
    if records.len() as u64 != uncompressed_size {
        return Err(format!(
            "it holds {} bytes uncompressed, its header says {uncompressed_size}",
            records.len()
        ));
    }
    let computed = crc32fast::hash(records);
    if saved_crc != 0 && computed != saved_crc {
        return Err(format!(
            "the CRC of its records is {computed:08X}, the chunk says {saved_crc:08X}"
        ));
    }
    let mut pos = 0;
    while pos < records.len() {
        let len = read_u64(records, pos + 1)
            .map_err(|_| format!("its records end inside a record header at byte {pos}"))?;
        let remain = records.len() - pos - HEAD_LEN;
        if len > remain as u64 {
            return Err(format!(
                "its record at uncompressed byte {pos} claims {len} bytes, {remain} remain"
            ));
        }
        let end = pos + HEAD_LEN + len as usize;
        check_fields(records[pos], &records[pos + HEAD_LEN..end]).map_err(|d| {
            format!(
                "its {} record at uncompressed byte {pos}: {d}",
                record_name(records[pos])
            )
        })?;
        pos = end;
    }
    Ok(())
}

/// A field of an MCAP record (the MCAP specification's layouts).
#[derive(Clone, Copy)]
enum Field {
    /// A fixed-size field of this many bytes.
    Fixed(usize),
    /// A string or byte array: u32 length, then the bytes.
    Bytes32,
    /// A byte array: u64 length, then the bytes.
    Bytes64,
    /// A map of strings to strings: u32 length of the entries, then the entries.
    StrMap,
    /// A map or array of fixed-size entries: u32 length of the entries, then them.
    FixedEntries,
}

/// The fields of the record `opcode` up to its variable tail (a message's data), or
/// None for opcodes without length-prefixed fields or unknown to this reader.
fn layout(opcode: u8) -> Option<&'static [Field]> {
    use Field::*;
    Some(match opcode {
        0x01 => &[Bytes32, Bytes32],
        0x03 => &[Fixed(2), Bytes32, Bytes32, Bytes32],
        0x04 => &[Fixed(4), Bytes32, Bytes32, StrMap],
        OP_CHUNK => &[Fixed(28), Bytes32, Bytes64],
        OP_MESSAGE_INDEX => &[Fixed(2), FixedEntries],
        0x08 => &[Fixed(32), FixedEntries, Fixed(8), Bytes32],
        0x09 => &[Fixed(16), Bytes32, Bytes32, Bytes64],
        0x0A => &[Fixed(40), Bytes32, Bytes32],
        0x0B => &[Fixed(42), FixedEntries],
        0x0C => &[Bytes32, StrMap],
        0x0D => &[Fixed(16), Bytes32],
        _ => return None,
    })
}

/// Every length-prefixed field of the record `opcode` with contents `body` fits in it,
/// and so does every string of its string maps: the MCAP reader sizes a buffer by such
/// a length before it reads the bytes (a string claiming 4 GB in a 26-byte header
/// record made `analyze` abort under a 3 GB address-space limit; found by `cargo
/// fuzz`, docs/reliability.md). Bytes after the known fields are allowed, as the
/// specification allows fields to be added.
fn check_fields(opcode: u8, body: &[u8]) -> Result<(), String> {
    let Some(fields) = layout(opcode) else {
        return Ok(());
    };
    let mut at = 0usize;
    for (i, f) in fields.iter().enumerate() {
        let past = |n: u64, at: usize| {
            format!(
                "its field {} claims {n} bytes at byte {at}, {} remain in the record",
                i + 1,
                body.len().saturating_sub(at)
            )
        };
        let (prefix, n) = match f {
            Field::Fixed(n) => (0, *n as u64),
            Field::Bytes64 => (8, read_u64(body, at)?),
            Field::Bytes32 | Field::StrMap | Field::FixedEntries => {
                (4, u64::from(read_u32(body, at)?))
            }
        };
        let start = at + prefix;
        if n > body.len().saturating_sub(start) as u64 {
            return Err(past(n, at));
        }
        let end = start + n as usize;
        if let Field::StrMap = f {
            let map = &body[start..end];
            let mut k = 0;
            while k < map.len() {
                let len = read_u32(map, k)? as usize;
                if len > map.len() - k - 4 {
                    return Err(format!(
                        "a string of its field {} claims {len} bytes, {} remain in the map",
                        i + 1,
                        map.len() - k - 4
                    ));
                }
                k += 4 + len;
            }
        }
        at = end;
    }
    Ok(())
}

/// What a top-level record with `opcode` is, for errors.
fn record_name(opcode: u8) -> &'static str {
    match opcode {
        0x01 => "header",
        OP_FOOTER => "footer",
        0x03 => "schema",
        0x04 => "channel",
        0x05 => "message",
        OP_CHUNK => "chunk",
        OP_DATA_END => "data end record",
        _ => "record",
    }
}

fn read_u64(b: &[u8], at: usize) -> Result<u64, String> {
    b.get(at..at.saturating_add(8))
        .map(|s| u64::from_le_bytes(s.try_into().expect("8 bytes")))
        .ok_or_else(|| format!("it is {} bytes long, too short for its fields", b.len()))
}

fn read_u32(b: &[u8], at: usize) -> Result<u32, String> {
    b.get(at..at.saturating_add(4))
        .map(|s| u32::from_le_bytes(s.try_into().expect("4 bytes")))
        .ok_or_else(|| format!("it is {} bytes long, too short for its fields", b.len()))
}
