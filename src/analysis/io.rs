//! The input side of `heapflow analyze`: surface profiles to analyse, read from a
//! laboratory profile CSV or from a rosbag2 bag that `heapflow sim` (or a recorder)
//! wrote, as [`ProfileScan`]s in time order, plus what a bag says about the vibration,
//! the internal velocity profiles and the geometry. [`write_profile_csv`] exports
//! scans to the same CSV format (bag -> CSV).
//!
//! # Profile CSV
//!
//! The format lab software exports, comma separated, one line per record:
//!
//! ```text
//! time_s, 0.000, 0.050, 0.100, ...      <- header: `time_s`, then every pixel's x [mm]
//! 0.00, 12.31, 12.30, , nan, ...        <- one scan: time [s], then heights [mm]
//! 0.02, 12.30, 12.30, 12.29, NaN, ...
//! ```
//!
//! A height that is empty or `nan` (any case) is no return. Fields may be surrounded by
//! spaces, lines may end in `\r\n`, the last line may or may not end in a newline, and
//! blank lines may follow the last scan (not come between scans). A UTF-8 byte order
//! mark before `time_s` is skipped. The x positions must be evenly spaced (to within
//! [`X_SPACING_TOLERANCE`] of the pitch) and increasing, times strictly increasing and
//! not negative (they become ROS stamps).
//!
//! A CSV becomes [`ProfileScan`]s as follows (SI units):
//! - `x_min` = the first x, `x_increment` = (last x - first x) / (pixels - 1);
//! - `header.stamp` = the time, `header.frame_id` = `"profiler"`;
//! - heights in metres, f32 NaN for no return; `intensities` 1 where there is a return
//!   and 0 where there is none, as heapflow's simulated profiler reports them;
//! - `scan_time` = the median time step (one scan: 0), `time_increment` = 0;
//! - `z_min` / `z_max` = the lowest / highest height in the whole file: a CSV carries
//!   no sensor range, so the range the data span is the honest NaN-free value (a file
//!   without a single return is refused).
//!
//! Errors name the file and, 1-based, the line and column concerned.
//!
//! # Bags
//!
//! [`read_bag`] reads `/profile` (required), `/vibration` and `/velocity_profile` (when
//! present). The bag's clock starts at the start of the vibration ramp; the paper's
//! t = 0 is the end of the ramp, which `/vibration` tells ([`Vibration::t0_s`]). The
//! geometry (2D planar or 3D axisymmetric) is not carried by any topic: `heapflow sim`
//! stores its scene in the bag's `custom_data` ([`crate::io::topics::SCENE_CUSTOM_DATA_KEY`])
//! and [`BagInput::geometry`] comes from there; bags without it (older bags, bags
//! recorded from the ROS graph) have `None`, and the caller must ask for the geometry.

use crate::io::bag::{BagError, BagReader, RawMessage};
use crate::io::cdr;
use crate::io::msgs::{Header, ProfileScan, RosMessage, Time, VelocityProfile, VibrationState};
use crate::io::topics;
use crate::io::topics::SCENE_CUSTOM_DATA_KEY;
use crate::scene::Scene;
use std::fs::File;
use std::io::{self, BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

/// [1] largest allowed distance of a header x position from the even grid through the
/// first and last x, as a fraction of the pitch. Loose enough for x printed with few
/// decimals (a 0.0333 mm pitch printed to 0.001 mm is off by up to 1.5 %), tight enough
/// to catch a missing or repeated column (which puts the middle half a pitch off).
pub const X_SPACING_TOLERANCE: f64 = 0.05;

/// [s] how far the bag-clock time of the paper's t = 0 may differ between two
/// `/vibration` messages (it is one number; stamps are whole nanoseconds).
const T0_TOLERANCE_S: f64 = 1e-6;

/// What went wrong reading or writing analysis input, saying what and where.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("{0}: the file is empty (a profile CSV starts with a `time_s, x...` header)")]
    EmptyCsv(PathBuf),
    #[error(
        "{path}: line 1, column 1: the header must start with `time_s` (then the x of \
         every pixel in mm), found {found:?}"
    )]
    BadHeader { path: PathBuf, found: String },
    #[error(
        "{path}: line 1: the header has {pixels} pixel column(s); at least 2 are needed \
         to know the pixel pitch"
    )]
    TooFewPixels { path: PathBuf, pixels: usize },
    #[error("{path}: line {line}, column {column}: {text:?} is not {what}")]
    BadField {
        path: PathBuf,
        line: usize,
        column: usize,
        text: String,
        what: &'static str,
    },
    #[error("{path}: line {line} is not UTF-8 text")]
    NotUtf8 { path: PathBuf, line: usize },
    #[error(
        "{path}: line {line} has {found} fields, but the header has {expected} (time_s \
         and one per pixel)"
    )]
    Ragged {
        path: PathBuf,
        line: usize,
        found: usize,
        expected: usize,
    },
    #[error("{path}: line {line} is blank, but scans follow on line {next}")]
    BlankLine {
        path: PathBuf,
        line: usize,
        next: usize,
    },
    #[error(
        "{path}: line {line}, column 1: time {time} s is not after {prev_time} s on line \
         {prev_line}; times must increase strictly"
    )]
    TimeNotIncreasing {
        path: PathBuf,
        line: usize,
        time: f64,
        prev_line: usize,
        prev_time: f64,
    },
    #[error("{path}: line {line}, column 1: time {time} s cannot be a ROS stamp: {reason}")]
    BadTime {
        path: PathBuf,
        line: usize,
        time: f64,
        reason: String,
    },
    #[error(
        "{path}: line 1, column {column}: x = {x_mm} mm is off the even pixel grid (expected \
         {expected_mm} mm from the first and last x; pitch {pitch_mm} mm); the x positions \
         must be evenly spaced"
    )]
    UnevenX {
        path: PathBuf,
        column: usize,
        x_mm: f64,
        expected_mm: f64,
        pitch_mm: f64,
    },
    #[error(
        "{path}: line 1: the x positions must increase, but the last ({last_mm} mm, column \
         {last_column}) is not above the first ({first_mm} mm, column 2)"
    )]
    XNotIncreasing {
        path: PathBuf,
        first_mm: f64,
        last_mm: f64,
        last_column: usize,
    },
    #[error("{path}: no pixel of any of the {scans} scans has a return (all heights empty or nan)")]
    NoReturns { path: PathBuf, scans: usize },
    #[error("{path}: {found} scan(s), but the analysis needs at least {min}")]
    TooFewScans {
        path: PathBuf,
        found: usize,
        min: usize,
    },
    #[error(transparent)]
    Bag(#[from] BagError),
    #[error(
        "{bag}: the bag has no /profile topic, so there are no surface profiles to analyse; \
         it has: {available}"
    )]
    NoProfileTopic { bag: PathBuf, available: String },
    #[error("{bag}: {topic} messages {first} and {second} have the same stamp {stamp_s} s")]
    DuplicateStamp {
        bag: PathBuf,
        topic: String,
        first: usize,
        second: usize,
        stamp_s: f64,
    },
    #[error(
        "{bag}: /vibration message {index} puts the paper's t = 0 at {t0_s} s on the bag \
         clock, message 0 at {first_t0_s} s; the bag's vibration record is inconsistent"
    )]
    InconsistentT0 {
        bag: PathBuf,
        index: usize,
        t0_s: f64,
        first_t0_s: f64,
    },
    #[error("{bag}: custom_data `{key}` does not hold a valid scene: {detail}")]
    BadSceneData {
        bag: PathBuf,
        key: &'static str,
        detail: String,
    },
    #[error("{0} does not exist (expected a profile CSV file or a rosbag2 bag directory)")]
    NoSuchInput(PathBuf),
    #[error(
        "{0} is neither a profile CSV (a file ending in .csv) nor a rosbag2 bag (a \
         directory with metadata.yaml, or its .mcap file)"
    )]
    UnknownInput(PathBuf),
    #[error("{path}: no scans to write (the CSV header needs the pixel positions of a scan)")]
    NothingToWrite { path: PathBuf },
    #[error(
        "{path}: scan {index} has {what} {found}, scan 0 has {expected}; one CSV holds \
         scans of one pixel geometry only"
    )]
    MixedGeometry {
        path: PathBuf,
        index: usize,
        what: &'static str,
        found: String,
        expected: String,
    },
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> InputError + '_ {
    move |source| InputError::Io {
        path: path.to_path_buf(),
        source,
    }
}

// ---------------------------------------------------------------------------------
// Profile CSV

/// Reads a profile CSV (see the module docs) into scans in time order; fewer than
/// `min_scans` scans is an error. The file is read line by line, each line parsed
/// straight into its scan, so memory holds the scans and one line.
pub fn read_profile_csv(path: &Path, min_scans: usize) -> Result<Vec<ProfileScan>, InputError> {
    let file = File::open(path).map_err(io_err(path))?;
    parse_profile_csv(BufReader::with_capacity(1 << 20, file), path, min_scans)
}

/// [`read_profile_csv`] from any reader; `origin` names the source in errors.
pub fn parse_profile_csv<R: BufRead>(
    mut reader: R,
    origin: &Path,
    min_scans: usize,
) -> Result<Vec<ProfileScan>, InputError> {
    let path = || origin.to_path_buf();
    let mut buf = Vec::with_capacity(1 << 14);
    let mut line_no = 0usize;

    // The header is line 1, blank or not: skipping leading blank lines would shift
    // every line number the user's editor shows.
    let n = read_line(&mut reader, &mut buf, origin)?;
    line_no += 1;
    let header = line_text(&buf[..n], origin, line_no)?;
    let header = header
        .strip_prefix('\u{feff}')
        .unwrap_or(header)
        .to_string();
    if n == 0 || (header.trim().is_empty() && rest_is_blank(&mut reader, &mut buf, origin)?) {
        return Err(InputError::EmptyCsv(path()));
    }
    let mut fields = header.split(',').map(str::trim);
    let first = fields.next().unwrap_or("");
    if first != "time_s" {
        return Err(InputError::BadHeader {
            path: path(),
            found: first.chars().take(40).collect(),
        });
    }
    let mut x_mm = Vec::new();
    for (k, f) in fields.enumerate() {
        x_mm.push(parse_number(f).filter(|v| v.is_finite()).ok_or_else(|| {
            InputError::BadField {
                path: path(),
                line: 1,
                column: k + 2,
                text: f.to_string(),
                what: "an x position in mm",
            }
        })?);
    }
    let (x_min, x_increment) = pixel_grid(&x_mm, origin)?;
    let pixels = x_mm.len();
    let expected_fields = pixels + 1;

    let mut scans: Vec<ProfileScan> = Vec::new();
    let mut prev: Option<(usize, f64)> = None;
    let mut blank_at: Option<usize> = None;
    let (mut z_lo, mut z_hi) = (f32::INFINITY, f32::NEG_INFINITY);
    loop {
        let n = read_line(&mut reader, &mut buf, origin)?;
        if n == 0 {
            break;
        }
        line_no += 1;
        let text = line_text(&buf[..n], origin, line_no)?;
        if text.trim().is_empty() {
            blank_at.get_or_insert(line_no);
            continue;
        }
        if let Some(line) = blank_at {
            return Err(InputError::BlankLine {
                path: path(),
                line,
                next: line_no,
            });
        }
        let mut fields = text.split(',');
        let t_text = fields.next().unwrap_or("").trim();
        let time = parse_number(t_text)
            .filter(|t| !t.is_nan())
            .ok_or_else(|| InputError::BadField {
                path: path(),
                line: line_no,
                column: 1,
                text: t_text.to_string(),
                what: "a time in seconds",
            })?;
        let stamp = Time::from_secs_f64(time).map_err(|e| InputError::BadTime {
            path: path(),
            line: line_no,
            time,
            reason: e.to_string(),
        })?;
        if let Some((prev_line, prev_time)) = prev
            && time <= prev_time
        {
            return Err(InputError::TimeNotIncreasing {
                path: path(),
                line: line_no,
                time,
                prev_line,
                prev_time,
            });
        }
        prev = Some((line_no, time));

        let mut heights = Vec::with_capacity(pixels);
        for (k, f) in fields.enumerate() {
            if k >= pixels {
                return Err(InputError::Ragged {
                    path: path(),
                    line: line_no,
                    found: text.split(',').count(),
                    expected: expected_fields,
                });
            }
            let f = f.trim();
            let h = if f.is_empty() || f.eq_ignore_ascii_case("nan") {
                f32::NAN
            } else {
                match parse_number(f) {
                    // f32 once in metres: a larger value would become inf, no return.
                    Some(v) if ((v / 1000.0) as f32).is_finite() => (v / 1000.0) as f32,
                    _ => {
                        return Err(InputError::BadField {
                            path: path(),
                            line: line_no,
                            column: k + 2,
                            text: f.to_string(),
                            what: "a height in mm within f32's range, about 3.4e41 mm \
                                   (empty or nan for no return)",
                        });
                    }
                }
            };
            if !h.is_nan() {
                z_lo = z_lo.min(h);
                z_hi = z_hi.max(h);
            }
            heights.push(h);
        }
        if heights.len() != pixels {
            return Err(InputError::Ragged {
                path: path(),
                line: line_no,
                found: heights.len() + 1,
                expected: expected_fields,
            });
        }
        let intensities = ProfileScan::return_intensities(&heights);
        scans.push(ProfileScan {
            header: Header {
                stamp,
                frame_id: "profiler".into(),
            },
            x_min,
            x_increment,
            scan_time: 0.0,
            time_increment: 0.0,
            z_min: 0.0,
            z_max: 0.0,
            heights,
            intensities,
        });
    }
    if scans.len() < min_scans {
        return Err(InputError::TooFewScans {
            path: path(),
            found: scans.len(),
            min: min_scans,
        });
    }
    if scans.is_empty() {
        return Ok(scans);
    }
    if z_lo > z_hi {
        return Err(InputError::NoReturns {
            path: path(),
            scans: scans.len(),
        });
    }
    let scan_time = median_step(&scans) as f32;
    for s in &mut scans {
        s.scan_time = scan_time;
        s.z_min = z_lo;
        s.z_max = z_hi;
    }
    Ok(scans)
}

/// Reads one line (with its terminator) into `buf`; 0 at the end of the input.
fn read_line<R: BufRead>(
    reader: &mut R,
    buf: &mut Vec<u8>,
    origin: &Path,
) -> Result<usize, InputError> {
    buf.clear();
    reader.read_until(b'\n', buf).map_err(io_err(origin))
}

fn rest_is_blank<R: BufRead>(
    reader: &mut R,
    buf: &mut Vec<u8>,
    origin: &Path,
) -> Result<bool, InputError> {
    loop {
        if read_line(reader, buf, origin)? == 0 {
            return Ok(true);
        }
        if !buf.iter().all(u8::is_ascii_whitespace) {
            return Ok(false);
        }
    }
}

/// A line without its `\n` or `\r\n`.
fn line_text<'a>(bytes: &'a [u8], origin: &Path, line: usize) -> Result<&'a str, InputError> {
    let bytes = bytes.strip_suffix(b"\n").unwrap_or(bytes);
    let bytes = bytes.strip_suffix(b"\r").unwrap_or(bytes);
    std::str::from_utf8(bytes).map_err(|_| InputError::NotUtf8 {
        path: origin.to_path_buf(),
        line,
    })
}

/// A decimal number. Rust's parser also takes `inf` and `nan`; callers decide what a
/// non-finite value means in their column.
fn parse_number(s: &str) -> Option<f64> {
    if s.is_empty() {
        return None;
    }
    s.parse::<f64>().ok()
}

/// (x_min [m], x_increment [m]) of the header's x positions [mm], checked to lie on an
/// even, increasing grid.
fn pixel_grid(x_mm: &[f64], origin: &Path) -> Result<(f32, f32), InputError> {
    let n = x_mm.len();
    if n < 2 {
        return Err(InputError::TooFewPixels {
            path: origin.to_path_buf(),
            pixels: n,
        });
    }
    let (first, last) = (x_mm[0], x_mm[n - 1]);
    if last <= first {
        return Err(InputError::XNotIncreasing {
            path: origin.to_path_buf(),
            first_mm: first,
            last_mm: last,
            last_column: n + 1,
        });
    }
    let pitch = (last - first) / (n - 1) as f64;
    for (p, &x) in x_mm.iter().enumerate() {
        let expected = first + p as f64 * pitch;
        if (x - expected).abs() > X_SPACING_TOLERANCE * pitch {
            return Err(InputError::UnevenX {
                path: origin.to_path_buf(),
                column: p + 2,
                x_mm: x,
                expected_mm: expected,
                pitch_mm: pitch,
            });
        }
    }
    Ok(((first / 1000.0) as f32, (pitch / 1000.0) as f32))
}

/// [s] median time between consecutive scans (0 for fewer than two).
fn median_step(scans: &[ProfileScan]) -> f64 {
    let mut steps: Vec<f64> = scans
        .windows(2)
        .map(|w| w[1].header.stamp.as_secs_f64() - w[0].header.stamp.as_secs_f64())
        .collect();
    if steps.is_empty() {
        return 0.0;
    }
    steps.sort_by(f64::total_cmp);
    let m = steps.len() / 2;
    if steps.len() % 2 == 1 {
        steps[m]
    } else {
        0.5 * (steps[m - 1] + steps[m])
    }
}

/// Writes `scans` as a profile CSV that [`read_profile_csv`] reads back: the header
/// gives x_min + p x_increment of every pixel p in mm, each line a scan's stamp in
/// seconds (on the scans' own clock, e.g. the bag's, whose 0 is the start of the
/// vibration ramp) and its heights in mm, `nan` for no return. Every number is written
/// with the fewest digits that read back exactly, so a round trip returns the same
/// stamps, x_min, x_increment and heights, bit for bit. All scans must share the pixel
/// geometry (x_min, x_increment, pixel count).
pub fn write_profile_csv(path: &Path, scans: &[ProfileScan]) -> Result<(), InputError> {
    let Some(first) = scans.first() else {
        return Err(InputError::NothingToWrite {
            path: path.to_path_buf(),
        });
    };
    for (index, s) in scans.iter().enumerate() {
        let mismatch = |what, found: String, expected: String| InputError::MixedGeometry {
            path: path.to_path_buf(),
            index,
            what,
            found,
            expected,
        };
        if s.heights.len() != first.heights.len() {
            return Err(mismatch(
                "pixel count",
                s.heights.len().to_string(),
                first.heights.len().to_string(),
            ));
        }
        if s.x_min.to_bits() != first.x_min.to_bits() {
            return Err(mismatch(
                "x_min [m]",
                s.x_min.to_string(),
                first.x_min.to_string(),
            ));
        }
        if s.x_increment.to_bits() != first.x_increment.to_bits() {
            return Err(mismatch(
                "x_increment [m]",
                s.x_increment.to_string(),
                first.x_increment.to_string(),
            ));
        }
    }
    let file = File::create(path).map_err(io_err(path))?;
    let mut w = BufWriter::with_capacity(1 << 20, file);
    let mut text = String::with_capacity(32);
    let mut write = |w: &mut BufWriter<File>| -> io::Result<()> {
        w.write_all(b"time_s")?;
        for x in &header_x_mm(first.x_min, first.x_increment, first.heights.len()) {
            write!(w, ",{x}")?;
        }
        w.write_all(b"\n")?;
        for s in scans {
            write!(w, "{}", s.header.stamp.as_secs_f64())?;
            for &h in &s.heights {
                if h.is_nan() {
                    w.write_all(b",nan")?;
                } else {
                    w.write_all(b",")?;
                    write_height_mm(w, h, &mut text)?;
                }
            }
            w.write_all(b"\n")?;
        }
        w.flush()
    };
    write(&mut w).map_err(io_err(path))
}

/// Writes height `h` [m] in mm as the shortest text that reads back to exactly `h`:
/// mostly the f32 shortest form of h * 1000 (`12.34`), else (about one value in ten)
/// the f64 shortest form, which always does.
fn write_height_mm(w: &mut impl Write, h: f32, text: &mut String) -> io::Result<()> {
    use std::fmt::Write as _;
    let mm = f64::from(h) * 1000.0;
    text.clear();
    write!(text, "{}", mm as f32).expect("formatting into a String cannot fail");
    let back = text.parse::<f64>().map(|v| (v / 1000.0) as f32);
    if back.ok().map(f32::to_bits) != Some(h.to_bits()) {
        text.clear();
        write!(text, "{mm}").expect("formatting into a String cannot fail");
    }
    w.write_all(text.as_bytes())
}

/// The header's x positions [mm] as text: with the fewest decimals (up to 9) that read
/// back to exactly the same f32 `x_min` and `x_increment`, so that 50 um pixels read
/// `0,0.05,0.1,...` and not `0,0.049999997,...` (50e-6 has no exact f32).
fn header_x_mm(x_min: f32, x_increment: f32, pixels: usize) -> Vec<String> {
    let (x0, dx) = (f64::from(x_min), f64::from(x_increment));
    let exact: Vec<f64> = (0..pixels).map(|p| (x0 + p as f64 * dx) * 1000.0).collect();
    let render = |decimals: usize| -> Vec<String> {
        exact
            .iter()
            .map(|x| {
                let s = format!("{x:.decimals$}");
                let s = if s.contains('.') {
                    s.trim_end_matches('0').trim_end_matches('.')
                } else {
                    &s
                };
                // "-0" would read back fine, but reads oddly.
                if s == "-0" { "0".into() } else { s.to_string() }
            })
            .collect()
    };
    for decimals in 1..=9 {
        let text = render(decimals);
        let parsed: Option<Vec<f64>> = text.iter().map(|t| t.parse().ok()).collect();
        if let Some(parsed) = parsed
            && pixel_grid(&parsed, Path::new("")).ok() == Some((x_min, x_increment))
        {
            return text;
        }
    }
    // Shortest round-trip f64 text always reads back to the same grid.
    exact.iter().map(|x| x.to_string()).collect()
}

// ---------------------------------------------------------------------------------
// Bags

pub use super::Geometry;

/// The drive of the disk over a stretch of the run in which it did not change.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VibrationSegment {
    /// [s] paper time t of the first `/vibration` message with this drive.
    pub t_start: f64,
    /// [m] amplitude A.
    pub amplitude: f64,
    /// [Hz] frequency f.
    pub frequency: f64,
    /// [1] Gamma = A (2 pi f)^2 / g.
    pub gamma: f64,
    /// [m/s] v_vib = A 2 pi f.
    pub v_vib: f64,
}

/// What a bag's `/vibration` topic says.
#[derive(Debug, Clone, PartialEq)]
pub struct Vibration {
    /// [s] the bag-clock time of the paper's t = 0 (the end of the ramp): paper t =
    /// stamp - t0_s for every message of the bag.
    pub t0_s: f64,
    /// The drive, one segment per change (amplitude and frequency are live parameters
    /// of the simulation node); a run with a fixed drive has one. Never empty.
    pub segments: Vec<VibrationSegment>,
    /// [1] messages read.
    pub messages: usize,
}

impl Vibration {
    /// The drive in force at paper time `t` [s] (the first segment before it starts).
    pub fn at(&self, t: f64) -> &VibrationSegment {
        self.segments
            .iter()
            .rev()
            .find(|s| s.t_start <= t)
            .unwrap_or(&self.segments[0])
    }

    /// The drive if it never changed during the bag, else None.
    pub fn constant(&self) -> Option<&VibrationSegment> {
        match self.segments.as_slice() {
            [one] => Some(one),
            _ => None,
        }
    }
}

/// Everything `heapflow analyze` takes from a bag.
#[derive(Debug, Clone)]
pub struct BagInput {
    /// The bag directory (or .mcap file) read.
    pub path: PathBuf,
    /// `/profile`, sorted by stamp (bag clock).
    pub scans: Vec<ProfileScan>,
    /// `/vibration`, None when the bag has no such topic (a recording of a real
    /// profiler, say) or it holds no messages.
    pub vibration: Option<Vibration>,
    /// `/velocity_profile` sorted by stamp; None when the bag has no such topic.
    pub velocity_profiles: Option<Vec<VelocityProfile>>,
    /// The scene `heapflow sim` ran, from the bag's custom_data; None for bags that do
    /// not carry one.
    pub scene: Option<Scene>,
    /// From the scene's dimension; None when the bag carries no scene: then the caller
    /// must be told the geometry.
    pub geometry: Option<Geometry>,
}

/// Reads a bag for analysis: a rosbag2 bag directory or its lone .mcap file. Needs a
/// `/profile` topic with at least `min_scans` scans.
pub fn read_bag(path: &Path, min_scans: usize) -> Result<BagInput, InputError> {
    let reader = BagReader::open(path)?;
    if reader.topic(topics::PROFILE).is_err() {
        return Err(InputError::NoProfileTopic {
            bag: path.to_path_buf(),
            available: topic_list(&reader),
        });
    }
    let mut profile = TopicDecoder::<ProfileScan>::new(&reader, topics::PROFILE)?;
    let mut vibration = match reader.topic(topics::VIBRATION) {
        Ok(_) => Some((
            TopicDecoder::<VibrationState>::new(&reader, topics::VIBRATION)?,
            VibrationAcc::default(),
        )),
        Err(_) => None,
    };
    let mut velocity = match reader.topic(topics::VELOCITY_PROFILE) {
        Ok(_) => Some(TopicDecoder::<VelocityProfile>::new(
            &reader,
            topics::VELOCITY_PROFILE,
        )?),
        Err(_) => None,
    };
    let mut scans = Vec::with_capacity(profile.expected);
    let mut velocity_profiles = Vec::with_capacity(velocity.as_ref().map_or(0, |v| v.expected));
    // One pass over the bag: every chunk is decompressed once, whatever the topics.
    for m in reader.messages() {
        let m = m?;
        if m.topic == profile.topic {
            scans.push(profile.decode(&m)?);
        } else if let Some((dec, acc)) = vibration.as_mut().filter(|(d, _)| m.topic == d.topic) {
            let index = dec.count;
            let v = dec.decode(&m)?;
            acc.add(&v, index, path)?;
        } else if let Some(dec) = velocity.as_mut().filter(|d| m.topic == d.topic) {
            velocity_profiles.push(dec.decode(&m)?);
        }
    }
    sort_by_stamp(&mut scans, |s| s.header.stamp, path, topics::PROFILE)?;
    if scans.len() < min_scans {
        return Err(InputError::TooFewScans {
            path: path.to_path_buf(),
            found: scans.len(),
            min: min_scans,
        });
    }
    let velocity_profiles = match velocity {
        Some(_) => {
            sort_by_stamp(
                &mut velocity_profiles,
                |m| m.header.stamp,
                path,
                topics::VELOCITY_PROFILE,
            )?;
            Some(velocity_profiles)
        }
        None => None,
    };
    let scene = match reader.custom_data().get(SCENE_CUSTOM_DATA_KEY) {
        Some(text) => Some(
            Scene::from_yaml_str(text, &format!("{} custom_data", path.display())).map_err(
                |e| InputError::BadSceneData {
                    bag: path.to_path_buf(),
                    key: SCENE_CUSTOM_DATA_KEY,
                    detail: e.to_string(),
                },
            )?,
        ),
        None => None,
    };
    let geometry = scene
        .as_ref()
        .and_then(|s| Geometry::from_dimension(s.dimension));
    Ok(BagInput {
        path: path.to_path_buf(),
        scans,
        vibration: vibration.and_then(|(_, acc)| acc.finish()),
        velocity_profiles,
        scene,
        geometry,
    })
}

fn topic_list(reader: &BagReader) -> String {
    let names: Vec<String> = reader
        .topics()
        .iter()
        .map(|t| format!("{} ({})", t.name, t.type_name))
        .collect();
    if names.is_empty() {
        "no topics at all".into()
    } else {
        names.join(", ")
    }
}

/// Decodes the messages of one topic as `T`, checking the topic's type first; errors
/// name the topic and the message's index on it.
struct TopicDecoder<T> {
    topic: String,
    type_name: String,
    /// [1] messages decoded so far: the index of the next one.
    count: usize,
    /// [1] messages the bag says the topic has.
    expected: usize,
    _type: std::marker::PhantomData<fn() -> T>,
}

impl<T: RosMessage> TopicDecoder<T> {
    fn new(reader: &BagReader, topic: &str) -> Result<Self, InputError> {
        let info = reader.topic(topic)?;
        if info.type_name != T::TYPE_NAME {
            return Err(BagError::TypeMismatch {
                topic: topic.to_string(),
                actual: info.type_name.clone(),
                requested: T::TYPE_NAME,
            }
            .into());
        }
        Ok(TopicDecoder {
            topic: topic.to_string(),
            type_name: info.type_name.clone(),
            count: 0,
            expected: info.message_count as usize,
            _type: std::marker::PhantomData,
        })
    }

    fn decode(&mut self, m: &RawMessage) -> Result<T, InputError> {
        let msg = cdr::from_slice::<T>(&m.data).map_err(|source| BagError::Decode {
            topic: self.topic.clone(),
            type_name: self.type_name.clone(),
            index: self.count,
            log_time_ns: m.log_time_ns,
            cause: source,
        })?;
        self.count += 1;
        Ok(msg)
    }
}

/// Sorts by stamp (a bag is in log-time order, which a recorder may have taken
/// slightly differently from the stamps); two messages with one stamp are an error.
fn sort_by_stamp<T>(
    v: &mut [T],
    stamp: impl Fn(&T) -> Time,
    bag: &Path,
    topic: &str,
) -> Result<(), InputError> {
    let mut order: Vec<usize> = (0..v.len()).collect();
    order.sort_by_key(|&i| stamp(&v[i]));
    for w in order.windows(2) {
        if stamp(&v[w[0]]) == stamp(&v[w[1]]) {
            return Err(InputError::DuplicateStamp {
                bag: bag.to_path_buf(),
                topic: topic.to_string(),
                first: w[0].min(w[1]),
                second: w[0].max(w[1]),
                stamp_s: stamp(&v[w[0]]).as_secs_f64(),
            });
        }
    }
    v.sort_by_key(|m| stamp(m));
    Ok(())
}

/// `/vibration` (1 kHz: millions of messages in a long run) folded into a summary as
/// it streams by.
#[derive(Default)]
struct VibrationAcc {
    t0: Option<f64>,
    segments: Vec<VibrationSegment>,
    messages: usize,
}

impl VibrationAcc {
    fn add(&mut self, v: &VibrationState, index: usize, bag: &Path) -> Result<(), InputError> {
        let this_t0 = v.header.stamp.as_secs_f64() - v.t;
        match self.t0 {
            None => self.t0 = Some(this_t0),
            Some(first) if (this_t0 - first).abs() > T0_TOLERANCE_S => {
                return Err(InputError::InconsistentT0 {
                    bag: bag.to_path_buf(),
                    index,
                    t0_s: this_t0,
                    first_t0_s: first,
                });
            }
            Some(_) => {}
        }
        let seg = VibrationSegment {
            t_start: v.t,
            amplitude: v.amplitude,
            frequency: v.frequency,
            gamma: v.gamma,
            v_vib: v.v_vib,
        };
        let same = self.segments.last().is_some_and(|s| {
            (s.amplitude, s.frequency, s.gamma, s.v_vib)
                == (seg.amplitude, seg.frequency, seg.gamma, seg.v_vib)
        });
        if !same {
            self.segments.push(seg);
        }
        self.messages += 1;
        Ok(())
    }

    /// None when no message came.
    fn finish(self) -> Option<Vibration> {
        self.t0.map(|t0_s| Vibration {
            t0_s,
            segments: self.segments,
            messages: self.messages,
        })
    }
}

// ---------------------------------------------------------------------------------
// Either

/// An input of `heapflow analyze`, told apart by its path.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum InputPath {
    /// A profile CSV file (name ending in `.csv`, any case).
    Csv(PathBuf),
    /// A rosbag2 bag: a directory, or a lone `.mcap` file. A path to a bag's
    /// `metadata.yaml` means its directory.
    Bag(PathBuf),
}

impl InputPath {
    /// Which kind of input `path` is, from what is there: a directory is a bag (whose
    /// reading then says if it is not one), a file ending in `.csv` a profile CSV, one
    /// ending in `.mcap` a bag; anything else is an error.
    pub fn detect(path: &Path) -> Result<InputPath, InputError> {
        let meta = match std::fs::metadata(path) {
            Ok(m) => m,
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                return Err(InputError::NoSuchInput(path.to_path_buf()));
            }
            Err(e) => return Err(io_err(path)(e)),
        };
        if meta.is_dir() {
            return Ok(InputPath::Bag(path.to_path_buf()));
        }
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        if name == crate::io::bag::METADATA_FILE
            && let Some(dir) = path.parent()
        {
            let dir = if dir.as_os_str().is_empty() {
                Path::new(".")
            } else {
                dir
            };
            return Ok(InputPath::Bag(dir.to_path_buf()));
        }
        if meta.is_file() && name.ends_with(".csv") {
            return Ok(InputPath::Csv(path.to_path_buf()));
        }
        if meta.is_file() && name.ends_with(".mcap") {
            return Ok(InputPath::Bag(path.to_path_buf()));
        }
        Err(InputError::UnknownInput(path.to_path_buf()))
    }

    /// The path.
    pub fn path(&self) -> &Path {
        match self {
            InputPath::Csv(p) | InputPath::Bag(p) => p,
        }
    }
}

/// Profiles to analyse, from either kind of input.
#[derive(Debug, Clone)]
pub enum Input {
    /// A profile CSV: scans only. Its times are the lab's clock; nothing in the file
    /// says where the paper's t = 0 is, the drive, or the geometry.
    Csv {
        path: PathBuf,
        scans: Vec<ProfileScan>,
    },
    /// A bag (boxed: it is much larger than the CSV variant).
    Bag(Box<BagInput>),
}

impl Input {
    /// Detects the kind of `path` and reads it; at least `min_scans` scans.
    pub fn read(path: &Path, min_scans: usize) -> Result<Input, InputError> {
        match InputPath::detect(path)? {
            InputPath::Csv(p) => Ok(Input::Csv {
                scans: read_profile_csv(&p, min_scans)?,
                path: p,
            }),
            InputPath::Bag(p) => Ok(Input::Bag(Box::new(read_bag(&p, min_scans)?))),
        }
    }

    /// The scans, in time order.
    pub fn scans(&self) -> &[ProfileScan] {
        match self {
            Input::Csv { scans, .. } => scans,
            Input::Bag(b) => &b.scans,
        }
    }

    /// The scans, taken out.
    pub fn into_scans(self) -> Vec<ProfileScan> {
        match self {
            Input::Csv { scans, .. } => scans,
            Input::Bag(b) => b.scans,
        }
    }

    /// [s] the scans' clock time of the paper's t = 0: from `/vibration` for a bag that
    /// has it, else None (a CSV's times, and a bag without /vibration, carry no ramp).
    pub fn t0_s(&self) -> Option<f64> {
        match self {
            Input::Csv { .. } => None,
            Input::Bag(b) => b.vibration.as_ref().map(|v| v.t0_s),
        }
    }

    /// The geometry, where the input says it (bags written by `heapflow sim`).
    pub fn geometry(&self) -> Option<Geometry> {
        match self {
            Input::Csv { .. } => None,
            Input::Bag(b) => b.geometry,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str, min: usize) -> Result<Vec<ProfileScan>, InputError> {
        parse_profile_csv(text.as_bytes(), Path::new("t.csv"), min)
    }

    #[test]
    fn a_small_csv_becomes_scans_in_si_units() {
        let text =
            "\u{feff}time_s, 0.0, 0.05 ,0.1\r\n0.5, 1.5, ,NaN\r\n0.52,1.25,2,3\r\n0.56,1,2,nan";
        let s = parse(text, 3).unwrap();
        assert_eq!(s.len(), 3);
        assert_eq!(s[0].header.stamp, Time::from_secs_f64(0.5).unwrap());
        assert_eq!(s[2].header.stamp, Time::from_secs_f64(0.56).unwrap());
        assert_eq!(s[0].header.frame_id, "profiler");
        assert_eq!(s[0].x_min, 0.0);
        assert_eq!(s[0].x_increment, 50e-6_f32);
        assert_eq!(s[0].heights[0], 1.5e-3_f32);
        assert!(s[0].heights[1].is_nan() && s[0].heights[2].is_nan());
        assert_eq!(s[0].intensities, [1.0, 0.0, 0.0]);
        assert_eq!(s[1].heights, [1.25e-3_f32, 2e-3, 3e-3]);
        // Steps 0.02 and 0.04: the median of two is their mean.
        assert!((s[0].scan_time - 0.03).abs() < 1e-7, "{}", s[0].scan_time);
        assert_eq!((s[1].z_min, s[1].z_max), (1e-3_f32, 3e-3_f32));
        assert_eq!(s[0].time_increment, 0.0);
    }

    #[test]
    fn median_step_ignores_a_dropped_scan() {
        let text = "time_s,0,1\n0,1,1\n0.02,1,1\n0.04,1,1\n0.1,1,1\n0.12,1,1\n";
        let s = parse(text, 1).unwrap();
        assert!((s[0].scan_time - 0.02).abs() < 1e-9, "{}", s[0].scan_time);
    }

    #[test]
    fn trailing_blank_lines_are_fine_but_not_blank_lines_between_scans() {
        assert_eq!(parse("time_s,0,1\n0,1,1\n\n  \n", 1).unwrap().len(), 1);
        let e = parse("time_s,0,1\n0,1,1\n\n0.1,1,1\n", 1).unwrap_err();
        assert!(e.to_string().contains("line 3 is blank"), "{e}");
    }
}
