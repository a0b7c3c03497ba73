//! The paper's figures as PNG and SVG files, for `heapflow analyze`: velocity against
//! slope with the NDT fit (Fig. 3a, 3c, 4a, 4f), height profiles h(r) at several times
//! (Fig. 1c; with a band of their spread over seeds, Fig. 2a), collapsed internal
//! velocity profiles (Fig. 4e) and the scaled shear-band thickness h_s/h against the
//! slope with a fitted and the paper's a (Fig. 4h); and, for `heapflow tradeoff`, error
//! against cost on log-log axes with the Pareto front; and, for `heapflow campaign`, a
//! fitted quantity against a swept condition (per-run points, condition means with
//! standard errors, the paper's value and its error as a band).
//!
//! The functions take plain numbers (SI units where they have units; the figures
//! show mm and mm/s), not the estimators' types, so any analysis can call them. Each
//! writes `<stem>.png` and `<stem>.svg` ([`WIDTH`] x [`HEIGHT`] pixels). Points that
//! are not finite are left out (a line is broken there); a figure without any finite
//! data still gets written, with the axes and a "no data" note, so that a report with
//! a missing panel says so instead of failing.
//!
//! Text is drawn with DejaVu Sans embedded in the binary (`assets/fonts/`, Bitstream
//! Vera license) and rasterised by `ab_glyph`: rendering never looks for system fonts
//! or fontconfig, so it works the same on a bare CI machine. The PNG's text is drawn
//! by a wrapper of the bitmap backend, not by plotters' own `ab_glyph` text path,
//! which drops each glyph's side bearing (uneven letter spacing, combining marks such
//! as the bar of v̄ landing on the next letter). The SVG files carry their text as
//! `<text>` elements in the `sans-serif` family.

use ab_glyph::{Font, FontRef, PxScale, ScaleFont, point};
use anyhow::{Context, Result, anyhow};
// BackendStyle and BackendTextStyle are named by path: imported, their methods would
// clash with plotters' Color methods of the same names.
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{FontStyle, register_font};
use plotters_backend::{BackendColor, BackendCoord, DrawingErrorKind, FontTransform};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// DejaVu Sans 2.37 (Debian fonts-dejavu-core), see assets/fonts/LICENSE-DejaVu.txt.
static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
/// The family the font is registered as: plotters' default for axis labels, so
/// every piece of text resolves to the embedded font.
const FAMILY: &str = "sans-serif";

/// [px] width of every figure.
pub const WIDTH: u32 = 900;
/// [px] height of every figure.
pub const HEIGHT: u32 = 650;

/// Series colours (the "tab10" palette): distinguishable, and readable on white.
const COLOURS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

fn colour(i: usize) -> RGBColor {
    COLOURS[i % COLOURS.len()]
}

/// The files a figure was written to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlotFiles {
    pub png: PathBuf,
    pub svg: PathBuf,
}

/// Points (or a line's vertices) with one legend entry.
#[derive(Debug, Clone, PartialEq)]
pub struct PointSet {
    /// Legend text, e.g. `r = 10 mm` or `t = 0.5 s`.
    pub label: String,
    /// (x, y) in the units the plotting function states.
    pub points: Vec<(f64, f64)>,
}

impl PointSet {
    pub fn new(label: impl Into<String>, points: Vec<(f64, f64)>) -> PointSet {
        PointSet {
            label: label.into(),
            points,
        }
    }
}

/// A fit of the NDT model, Eq. (1) (bulk, `c`) or Eq. (16) (surface, `c_0`):
/// v = (c v_vib / mu^2) |grad h| / (1 - (|grad h| / mu)^2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NdtCurve {
    /// [1] conversion efficiency c (or c_0).
    pub c: f64,
    /// [1] its standard error (NaN if unknown).
    pub c_err: f64,
    /// [1] mu, where the velocity diverges.
    pub mu: f64,
    /// [1] standard error of mu; None when mu was fixed, not fitted.
    pub mu_err: Option<f64>,
    /// [m/s] v_vib = A 2 pi f.
    pub v_vib: f64,
}

impl NdtCurve {
    /// [m/s] the model's velocity at slope `s` [1] (NaN at and beyond mu).
    pub fn velocity(&self, s: f64) -> f64 {
        let q = s / self.mu;
        if q.abs() >= 1.0 {
            return f64::NAN;
        }
        self.c * self.v_vib / (self.mu * self.mu) * s / (1.0 - q * q)
    }
}

/// Velocity against slope: paper Fig. 3a (v̄_t, with `c`), Fig. 3c (v_t0, with
/// `c_0`), and their DEM counterparts Fig. 4a and 4f.
#[derive(Debug, Clone, Copy)]
pub struct VelocitySlopeFigure<'a> {
    /// Caption, e.g. `Depth-averaged velocity (Fig. 3a)`.
    pub title: &'a str,
    /// The velocity's symbol for the y axis, e.g. `v̄ₜ` or `vₜ₀`; `[mm/s]` is added.
    pub velocity: &'a str,
    /// The efficiency's symbol in the fit box: `c` or `c₀`.
    pub efficiency: &'a str,
    /// One set per analysis position: (|grad h| [1], velocity [m/s]).
    pub sets: &'a [PointSet],
    /// The fit to draw: the dashed curve, the line at mu and the box with c and mu.
    pub fit: Option<NdtCurve>,
}

/// Writes a velocity-slope figure (see [`VelocitySlopeFigure`]).
pub fn velocity_vs_slope(stem: &Path, fig: &VelocitySlopeFigure<'_>) -> Result<PlotFiles> {
    save(stem, &Figure::VelocitySlope(*fig))
}

/// Surface profiles h(r) at several times, paper Fig. 1c: one line per set of
/// (r [m], h [m]) points, labelled e.g. `t = 0.5 s`.
pub fn height_profiles(stem: &Path, title: &str, profiles: &[PointSet]) -> Result<PlotFiles> {
    save(
        stem,
        &Figure::Heights {
            title,
            profiles,
            spread: &[],
        },
    )
}

/// Mean surface profiles with their spread, paper Fig. 2a pooled over runs: the lines
/// of [`height_profiles`], each in a shaded band of ± `spread[i][j]` [m] about the
/// point `profiles[i].points[j]` (no band where the spread is not finite). `spread`
/// has one entry per profile, each as long as its points.
pub fn height_profile_bands(
    stem: &Path,
    title: &str,
    profiles: &[PointSet],
    spread: &[Vec<f64>],
) -> Result<PlotFiles> {
    if spread.len() != profiles.len()
        || spread
            .iter()
            .zip(profiles)
            .any(|(s, p)| s.len() != p.points.len())
    {
        return Err(anyhow!(
            "{}: the spread needs one value per profile point",
            stem.display()
        ));
    }
    save(
        stem,
        &Figure::Heights {
            title,
            profiles,
            spread,
        },
    )
}

/// Collapsed internal velocity profiles, paper Fig. 4e: (z'/h_s [1], v_t/v_t0 [1])
/// points per set (e.g. per position) and the curve exp(-z'/h_s) they collapse on.
pub fn collapsed_velocity_profiles(
    stem: &Path,
    title: &str,
    sets: &[PointSet],
) -> Result<PlotFiles> {
    save(stem, &Figure::Collapse { title, sets })
}

/// Scaled shear-band thickness against slope, paper Fig. 4h: (|grad h| [1], h_s/h
/// [1]) points per set and, given `fit` = (a, standard error of a), the line
/// h_s/h = a |grad h| of Eq. (19) (dashed, black); given `paper` = the paper's a, its
/// line as well (solid, red).
pub fn shear_band_thickness(
    stem: &Path,
    title: &str,
    sets: &[PointSet],
    fit: Option<(f64, f64)>,
    paper: Option<f64>,
) -> Result<PlotFiles> {
    save(
        stem,
        &Figure::ShearBand {
            title,
            sets,
            fit,
            paper,
        },
    )
}

/// Error against cost on log-log axes (`heapflow tradeoff`): one line per set of
/// (wall seconds per simulated second [1], relative error [1]) points, labelled by the
/// knob, and the Pareto front (the same units) as a dashed black line with rings.
/// Points that are not finite or not positive are left out (log axes).
pub fn error_vs_cost(
    stem: &Path,
    title: &str,
    curves: &[PointSet],
    front: &[(f64, f64)],
) -> Result<PlotFiles> {
    save(
        stem,
        &Figure::ErrorCost {
            title,
            curves,
            front,
        },
    )
}

/// The paper's value of a quantity, drawn as a line with a band of its error.
#[derive(Clone, Debug)]
pub struct Reference {
    /// The value [the quantity's unit].
    pub value: f64,
    /// Its one-sigma error, when the paper gives one.
    pub err: Option<f64>,
    /// Legend text, e.g. "paper: 0.068 ± 0.014".
    pub label: String,
}

/// A quantity against a swept condition (`heapflow campaign`).
pub struct SweepFigure<'a> {
    /// Title.
    pub title: &'a str,
    /// x-axis label, with its unit.
    pub x_desc: &'a str,
    /// y-axis label, with its unit.
    pub y_desc: &'a str,
    /// One point per run (x, value).
    pub runs: &'a [(f64, f64)],
    /// Per condition: (x, mean, standard error of the mean; NaN when n < 2).
    pub means: &'a [(f64, f64, f64)],
    /// The paper's value, when it has one.
    pub reference: Option<Reference>,
}

/// A fitted quantity against a swept condition: grey rings per run, black means with
/// standard-error bars, and the paper's value as a dashed red line in a shaded band
/// of its error.
pub fn sweep(stem: &Path, fig: &SweepFigure<'_>) -> Result<PlotFiles> {
    save(stem, &Figure::Sweep(fig))
}

enum Figure<'a> {
    VelocitySlope(VelocitySlopeFigure<'a>),
    Heights {
        title: &'a str,
        profiles: &'a [PointSet],
        /// Empty, or one band half-width per point of each profile.
        spread: &'a [Vec<f64>],
    },
    Collapse {
        title: &'a str,
        sets: &'a [PointSet],
    },
    ShearBand {
        title: &'a str,
        sets: &'a [PointSet],
        fit: Option<(f64, f64)>,
        paper: Option<f64>,
    },
    ErrorCost {
        title: &'a str,
        curves: &'a [PointSet],
        front: &'a [(f64, f64)],
    },
    Sweep(&'a SweepFigure<'a>),
}

/// `<stem>.<ext>`, keeping any dots already in the stem's name.
fn with_ext(stem: &Path, ext: &str) -> PathBuf {
    let mut s = stem.as_os_str().to_os_string();
    s.push(".");
    s.push(ext);
    PathBuf::from(s)
}

fn ensure_font() -> Result<()> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            register_font(FAMILY, FontStyle::Normal, FONT)
                .map_err(|_| "the embedded DejaVu Sans font does not parse".to_string())
        })
        .clone()
        .map_err(|e| anyhow!(e))
}

/// The embedded font, parsed once.
fn font() -> Result<&'static FontRef<'static>, ab_glyph::InvalidFont> {
    static PARSED: OnceLock<Result<FontRef<'static>, ab_glyph::InvalidFont>> = OnceLock::new();
    PARSED
        .get_or_init(|| FontRef::try_from_slice(FONT))
        .as_ref()
        .map_err(|e| *e)
}

/// Glyphs of `text` laid out on one line at `size` px (plotters' font size, used as
/// ab_glyph's pixel scale as plotters does), origin at the top left of the line box:
/// (glyphs, width, height) [px].
fn layout(font: &FontRef<'static>, size: f64, text: &str) -> (Vec<ab_glyph::Glyph>, f32, f32) {
    let sf = font.as_scaled(PxScale::from(size as f32));
    let (mut caret, mut prev) = (0.0f32, None);
    let mut glyphs = Vec::with_capacity(text.len());
    for c in text.chars() {
        let id = sf.glyph_id(c);
        if let Some(p) = prev {
            caret += sf.kern(p, id);
        }
        glyphs.push(id.with_scale_and_position(sf.scale(), point(caret, sf.ascent())));
        caret += sf.h_advance(id);
        prev = Some(id);
    }
    (glyphs, caret, sf.ascent() - sf.descent())
}

/// plotters' bitmap backend with its text drawn from the embedded font, each glyph at
/// its own bounds (side bearings, kerning and combining marks as the font means them).
/// Everything else is the bitmap backend's.
struct GlyphBackend<'a>(BitMapBackend<'a>);

type BitmapError<'a> = <BitMapBackend<'a> as DrawingBackend>::ErrorType;

fn font_error<E: std::error::Error + Send + Sync>(e: ab_glyph::InvalidFont) -> DrawingErrorKind<E> {
    DrawingErrorKind::FontError(Box::new(e))
}

impl<'a> DrawingBackend for GlyphBackend<'a> {
    type ErrorType = BitmapError<'a>;

    fn get_size(&self) -> (u32, u32) {
        self.0.get_size()
    }
    fn ensure_prepared(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.ensure_prepared()
    }
    fn present(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.present()
    }
    fn draw_pixel(
        &mut self,
        point: BackendCoord,
        color: BackendColor,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_pixel(point, color)
    }
    fn draw_line<S: plotters_backend::BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_line(from, to, style)
    }
    fn draw_rect<S: plotters_backend::BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_rect(upper_left, bottom_right, style, fill)
    }
    fn draw_path<S: plotters_backend::BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_path(path, style)
    }
    fn draw_circle<S: plotters_backend::BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_circle(center, radius, style, fill)
    }
    fn fill_polygon<S: plotters_backend::BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.fill_polygon(vert, style)
    }
    fn blit_bitmap(
        &mut self,
        pos: BackendCoord,
        size: (u32, u32),
        src: &[u8],
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.blit_bitmap(pos, size, src)
    }

    fn estimate_text_size<S: plotters_backend::BackendTextStyle>(
        &self,
        text: &str,
        style: &S,
    ) -> Result<(u32, u32), DrawingErrorKind<Self::ErrorType>> {
        let (_, w, h) = layout(font().map_err(font_error)?, style.size(), text);
        Ok((w.ceil() as u32, h.ceil() as u32))
    }

    fn draw_text<S: plotters_backend::BackendTextStyle>(
        &mut self,
        text: &str,
        style: &S,
        pos: BackendCoord,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        let color = style.color();
        if color.alpha == 0.0 {
            return Ok(());
        }
        let font = font().map_err(font_error)?;
        let (glyphs, w, h) = layout(font, style.size(), text);
        let anchor = style.anchor();
        let dx = match anchor.h_pos {
            HPos::Left => 0.0,
            HPos::Center => -w / 2.0,
            HPos::Right => -w,
        };
        let dy = match anchor.v_pos {
            VPos::Top => 0.0,
            VPos::Center => -h / 2.0,
            VPos::Bottom => -h,
        };
        let trans: FontTransform = style.transform();
        let mut result = Ok(());
        for g in glyphs {
            let Some(outline) = font.outline_glyph(g) else {
                continue; // a space
            };
            let b = outline.px_bounds();
            let (ox, oy) = ((b.min.x + dx).round() as i32, (b.min.y + dy).round() as i32);
            outline.draw(|x, y, coverage| {
                if result.is_err() || coverage <= 0.0 {
                    return;
                }
                let (tx, ty) = trans.transform(ox + x as i32, oy + y as i32);
                let c = BackendColor {
                    alpha: color.alpha * f64::from(coverage.min(1.0)),
                    rgb: color.rgb,
                };
                result = self.0.draw_pixel((pos.0 + tx, pos.1 + ty), c);
            });
            std::mem::replace(&mut result, Ok(()))?;
        }
        Ok(())
    }
}

fn save(stem: &Path, fig: &Figure<'_>) -> Result<PlotFiles> {
    ensure_font()?;
    let files = PlotFiles {
        png: with_ext(stem, "png"),
        svg: with_ext(stem, "svg"),
    };
    if let Some(dir) = files.png.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create the plot directory {}", dir.display()))?;
    }
    {
        let root =
            GlyphBackend(BitMapBackend::new(&files.png, (WIDTH, HEIGHT))).into_drawing_area();
        fig.draw(&root)
            .and_then(|()| Ok(root.present()?))
            .with_context(|| format!("drawing {}", files.png.display()))?;
    }
    {
        let root = SVGBackend::new(&files.svg, (WIDTH, HEIGHT)).into_drawing_area();
        fig.draw(&root)
            .and_then(|()| Ok(root.present()?))
            .with_context(|| format!("drawing {}", files.svg.display()))?;
    }
    // The backends report write errors only on present(); check the files are there.
    for p in [&files.png, &files.svg] {
        let len = std::fs::metadata(p)
            .with_context(|| format!("plot {} was not written", p.display()))?
            .len();
        if len == 0 {
            return Err(anyhow!("plot {} is empty", p.display()));
        }
    }
    Ok(files)
}

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The finite points of a set.
fn finite(points: &[(f64, f64)]) -> impl Iterator<Item = (f64, f64)> + Clone + '_ {
    points
        .iter()
        .copied()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
}

/// A padded axis range over `values` (finite ones), from 0 when `from_zero` and all
/// are positive; a fixed range when there are none, a widened one when they are all
/// equal.
fn axis_range(values: impl Iterator<Item = f64>, from_zero: bool, pad: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        return (0.0, 1.0);
    }
    if from_zero {
        lo = lo.min(0.0);
        hi = hi.max(0.0);
    }
    if hi - lo <= f64::EPSILON * hi.abs().max(lo.abs()).max(1e-300) {
        let w = if hi == 0.0 { 1.0 } else { 0.1 * hi.abs() };
        return (lo - w, hi + w);
    }
    let span = hi - lo;
    let lo = if from_zero && lo >= 0.0 {
        lo
    } else {
        lo - pad * span
    };
    (lo, hi + pad * span)
}

struct Axes<'t> {
    title: &'t str,
    x_desc: String,
    y_desc: String,
    x: (f64, f64),
    y: (f64, f64),
}

fn chart<'a, DB: DrawingBackend>(
    root: &'a DrawingArea<DB, Shift>,
    ax: &Axes<'_>,
) -> Result<Chart<'a, DB>>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(root)
        .caption(ax.title, (FAMILY, 24))
        .margin(18)
        .x_label_area_size(55)
        .y_label_area_size(80)
        .build_cartesian_2d(ax.x.0..ax.x.1, ax.y.0..ax.y.1)?;
    chart
        .configure_mesh()
        .x_desc(ax.x_desc.as_str())
        .y_desc(ax.y_desc.as_str())
        .label_style((FAMILY, 16))
        .axis_desc_style((FAMILY, 20))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(215, 215, 215))
        .draw()?;
    Ok(chart)
}

fn legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    pos: SeriesLabelPosition,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    chart
        .configure_series_labels()
        .position(pos)
        .margin(12)
        .label_font((FAMILY, 17))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

/// "no data" in the middle of the plotting area, whose pixel ranges are `area`
/// (`chart.plotting_area().get_pixel_range()`, for a chart of any coordinates).
fn no_data_note<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    area: (std::ops::Range<i32>, std::ops::Range<i32>),
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let (xr, yr) = area;
    let style = TextStyle::from((FAMILY, 28).into_font())
        .color(&RGBColor(120, 120, 120))
        .pos(Pos::new(HPos::Center, VPos::Center));
    root.draw(&Text::new(
        "no data",
        ((xr.start + xr.end) / 2, (yr.start + yr.end) / 2),
        style,
    ))?;
    Ok(())
}

/// A box of text lines in a corner of the plotting area (`right`, `bottom`).
fn text_box<'a, DB: DrawingBackend + 'a>(
    root: &DrawingArea<DB, Shift>,
    chart: &Chart<'a, DB>,
    lines: &[String],
    right: bool,
    bottom: bool,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    if lines.is_empty() {
        return Ok(());
    }
    let font = TextStyle::from((FAMILY, 18).into_font());
    let (mut w, line_h) = (0u32, 24i32);
    for l in lines {
        let (lw, _) = root.estimate_text_size(l, &font)?;
        w = w.max(lw);
    }
    let (pad, margin) = (10i32, 12i32);
    let (bw, bh) = (
        w as i32 + 2 * pad,
        lines.len() as i32 * line_h + 2 * pad - 6,
    );
    let (xr, yr) = chart.plotting_area().get_pixel_range();
    let x0 = if right {
        xr.end - margin - bw
    } else {
        xr.start + margin
    };
    let y0 = if bottom {
        yr.end - margin - bh
    } else {
        yr.start + margin
    };
    root.draw(&Rectangle::new(
        [(x0, y0), (x0 + bw, y0 + bh)],
        WHITE.mix(0.9).filled(),
    ))?;
    root.draw(&Rectangle::new(
        [(x0, y0), (x0 + bw, y0 + bh)],
        BLACK.stroke_width(1),
    ))?;
    for (i, l) in lines.iter().enumerate() {
        root.draw(&Text::new(
            l.as_str(),
            (x0 + pad, y0 + pad + i as i32 * line_h),
            font.clone(),
        ))?;
    }
    Ok(())
}

fn scatter<'a, DB: DrawingBackend + 'a>(chart: &mut Chart<'a, DB>, sets: &[PointSet]) -> Result<()>
where
    DB::ErrorType: 'static,
{
    for (i, set) in sets.iter().enumerate() {
        let c = colour(i);
        chart
            .draw_series(finite(&set.points).map(|p| Circle::new(p, 4, c.filled())))?
            .label(set.label.as_str())
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, c.filled()));
    }
    Ok(())
}

/// Digits after the point for a value with standard error `err`: one significant
/// digit of the error (two when it starts with 1), `fallback` when it is unknown.
fn decimals_for(err: f64, fallback: usize) -> usize {
    if !(err.is_finite() && err > 0.0) {
        return fallback;
    }
    let e = err.log10().floor();
    let leading = err / 10f64.powf(e);
    let d = -e + if leading < 2.0 { 1.0 } else { 0.0 };
    d.clamp(0.0, 10.0) as usize
}

fn value_pm(value: f64, err: f64, fallback: usize) -> String {
    let d = decimals_for(err, fallback);
    if err.is_finite() && err > 0.0 {
        format!("{value:.d$} ± {err:.d$}")
    } else {
        format!("{value:.d$}")
    }
}

impl Figure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        match self {
            Figure::VelocitySlope(f) => draw_velocity_slope(root, f),
            Figure::Heights {
                title,
                profiles,
                spread,
            } => draw_heights(root, title, profiles, spread),
            Figure::Collapse { title, sets } => draw_collapse(root, title, sets),
            Figure::ShearBand {
                title,
                sets,
                fit,
                paper,
            } => draw_shear_band(root, title, sets, *fit, *paper),
            Figure::ErrorCost {
                title,
                curves,
                front,
            } => draw_error_cost(root, title, curves, front),
            Figure::Sweep(f) => draw_sweep(root, f),
        }
    }
}

/// [mm/s] per [m/s].
const MM: f64 = 1000.0;

fn draw_velocity_slope<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    f: &VelocitySlopeFigure<'_>,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    // Data in the figure's units: slope [1], velocity [mm/s].
    let sets: Vec<PointSet> = f
        .sets
        .iter()
        .map(|s| PointSet {
            label: s.label.clone(),
            points: s.points.iter().map(|&(x, v)| (x, v * MM)).collect(),
        })
        .collect();
    let all = || sets.iter().flat_map(|s| finite(&s.points));
    let has_data = all().next().is_some();
    let fit = f
        .fit
        .filter(|c| c.mu.is_finite() && c.mu > 0.0 && c.c.is_finite() && c.v_vib.is_finite());
    let mu = fit.map(|c| c.mu);
    let x = axis_range(all().map(|p| p.0).chain(mu.map(|m| m * 1.15)), true, 0.03);
    let y = if has_data {
        axis_range(all().map(|p| p.1), true, 0.1)
    } else if let Some(c) = fit {
        axis_range(std::iter::once(c.velocity(0.9 * c.mu) * MM), true, 0.1)
    } else {
        (0.0, 1.0)
    };
    let ax = Axes {
        title: f.title,
        x_desc: "|∇h|".into(),
        y_desc: format!("{} [mm/s]", f.velocity),
        x,
        y,
    };
    let mut chart = chart(root, &ax)?;
    scatter(&mut chart, &sets)?;
    if let Some(c) = fit {
        // The curve up to where it leaves the plot or gets within 1 % of mu.
        let s_end = (0.99 * c.mu).min(x.1);
        let n = 400;
        let mut curve = Vec::with_capacity(n + 1);
        for k in 0..=n {
            let s = x.0.max(0.0) + (s_end - x.0.max(0.0)) * k as f64 / n as f64;
            let v = c.velocity(s) * MM;
            if !v.is_finite() {
                break;
            }
            if v > y.1 {
                // End exactly at the top edge: the last stretch, by bisection.
                let (mut a, mut b) = (curve.last().map_or(0.0, |p: &(f64, f64)| p.0), s);
                for _ in 0..50 {
                    let m = 0.5 * (a + b);
                    if c.velocity(m) * MM > y.1 {
                        b = m;
                    } else {
                        a = m;
                    }
                }
                curve.push((a, c.velocity(a) * MM));
                break;
            }
            if v >= y.0 {
                curve.push((s, v));
            }
        }
        let black = BLACK.stroke_width(2);
        chart
            .draw_series(DashedLineSeries::new(curve, 10, 6, black))?
            .label("NDT model")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 8, y)], BLACK.stroke_width(2)));
        // The line's label is a marker; the box below gives mu to its error.
        let mu_text = format!("μ = {:.2}", c.mu);
        if c.mu >= x.0 && c.mu <= x.1 {
            chart.draw_series(LineSeries::new(
                [(c.mu, y.0), (c.mu, y.1)],
                RGBColor(90, 90, 90).stroke_width(2),
            ))?;
            // Beside the line's top end, clear of the line and the frame.
            let (px, py) = chart.backend_coord(&(c.mu, y.1));
            root.draw(&Text::new(
                mu_text,
                (px + 7, py + 6),
                TextStyle::from((FAMILY, 18).into_font()).pos(Pos::new(HPos::Left, VPos::Top)),
            ))?;
        }
        let mut lines = vec![
            format!("{} = {}", f.efficiency, value_pm(c.c, c.c_err, 3)),
            match c.mu_err {
                Some(e) => format!("μ = {}", value_pm(c.mu, e, 2)),
                None => format!("μ = {:.2} (fixed)", c.mu),
            },
        ];
        lines.push(format!("v_vib = {:.1} mm/s", c.v_vib * MM));
        text_box(root, &chart, &lines, true, true)?;
    }
    if !sets.is_empty() || fit.is_some() {
        legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    }
    if !has_data {
        no_data_note(root, chart.plotting_area().get_pixel_range())?;
    }
    Ok(())
}

/// Splits a line's vertices at non-finite points into runs to draw.
fn runs(points: &[(f64, f64)]) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
    for &(x, y) in points {
        if x.is_finite() && y.is_finite() {
            out.last_mut().expect("never empty").push((x, y));
        } else if !out.last().expect("never empty").is_empty() {
            out.push(Vec::new());
        }
    }
    out.retain(|r| !r.is_empty());
    out
}

fn draw_heights<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    profiles: &[PointSet],
    spread: &[Vec<f64>],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let mm: Vec<PointSet> = profiles
        .iter()
        .map(|s| PointSet {
            label: s.label.clone(),
            points: s.points.iter().map(|&(r, h)| (r * MM, h * MM)).collect(),
        })
        .collect();
    // Per profile: the band's (r, low, high) [mm], NaN where there is none.
    let bands: Vec<Vec<(f64, f64, f64)>> = spread
        .iter()
        .zip(&mm)
        .map(|(sp, set)| {
            set.points
                .iter()
                .zip(sp)
                .map(|(&(r, h), &e)| (r, h - e * MM, h + e * MM))
                .collect()
        })
        .collect();
    let all = || mm.iter().flat_map(|s| finite(&s.points));
    let band_ends = || {
        bands
            .iter()
            .flatten()
            .filter(|b| b.0.is_finite())
            .flat_map(|b| [b.1, b.2])
    };
    let has_data = all().next().is_some();
    let ax = Axes {
        title,
        x_desc: "r [mm]".into(),
        y_desc: "h [mm]".into(),
        x: axis_range(all().map(|p| p.0), true, 0.02),
        y: axis_range(all().map(|p| p.1).chain(band_ends()), true, 0.08),
    };
    let mut chart = chart(root, &ax)?;
    // Bands first, so that every line stays visible above them.
    for (i, band) in bands.iter().enumerate() {
        let c = colour(i);
        let pts: Vec<(f64, f64)> = band.iter().map(|b| (b.0, b.1)).collect();
        for run in runs(&pts) {
            // The run's stretch of the band: the upper edge out, the lower one back.
            let (r0, r1) = (run[0].0, run[run.len() - 1].0);
            let seg: Vec<&(f64, f64, f64)> = band
                .iter()
                .filter(|b| b.0 >= r0 && b.0 <= r1 && b.2.is_finite())
                .collect();
            let poly: Vec<(f64, f64)> = seg
                .iter()
                .map(|b| (b.0, b.2))
                .chain(seg.iter().rev().map(|b| (b.0, b.1)))
                .collect();
            chart.draw_series(std::iter::once(Polygon::new(poly, c.mix(0.2).filled())))?;
        }
    }
    for (i, set) in mm.iter().enumerate() {
        let c = colour(i);
        let mut first = true;
        for run in runs(&set.points) {
            let series = chart.draw_series(LineSeries::new(run, c.stroke_width(2)))?;
            if first {
                series.label(set.label.as_str()).legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 18, y)], c.stroke_width(3))
                });
                first = false;
            }
        }
        if first {
            // No finite vertex: still list the set, so its label is not lost.
            chart
                .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
                .label(set.label.as_str())
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], c.stroke_width(3)));
        }
    }
    if !mm.is_empty() {
        legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    }
    if !has_data {
        no_data_note(root, chart.plotting_area().get_pixel_range())?;
    }
    Ok(())
}

/// A log axis's tick label: plain digits from 0.001 to 10^4 (`0.02`, `300`), powers of
/// ten beyond (`1e-5`).
fn log_label(v: f64) -> String {
    if (1e-3..1e4).contains(&v.abs()) {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{v:.0e}")
    }
}

/// (lo, hi) of a log axis: whole decades around the positive finite values.
fn log_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite() && *v > 0.0) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        return (0.1, 10.0);
    }
    let (a, b) = (lo.log10().floor(), hi.log10().ceil());
    let b = if b <= a { a + 1.0 } else { b };
    (10f64.powf(a), 10f64.powf(b))
}

fn draw_error_cost<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    curves: &[PointSet],
    front: &[(f64, f64)],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let pos = |p: &&(f64, f64)| p.0.is_finite() && p.1.is_finite() && p.0 > 0.0 && p.1 > 0.0;
    let all = || {
        curves
            .iter()
            .flat_map(|s| s.points.iter())
            .chain(front.iter())
            .filter(pos)
    };
    let has_data = all().next().is_some();
    let x = log_range(all().map(|p| p.0));
    let y = log_range(all().map(|p| p.1));
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(root)
        .caption(title, (FAMILY, 24))
        .margin(18)
        .x_label_area_size(55)
        .y_label_area_size(80)
        .build_cartesian_2d((x.0..x.1).log_scale(), (y.0..y.1).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("wall seconds per simulated second")
        .y_desc("largest relative error")
        .x_label_formatter(&|v| log_label(*v))
        .y_label_formatter(&|v| log_label(*v))
        .label_style((FAMILY, 16))
        .axis_desc_style((FAMILY, 20))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(215, 215, 215))
        .draw()?;
    for (i, set) in curves.iter().enumerate() {
        let c = colour(i);
        let pts: Vec<(f64, f64)> = set.points.iter().filter(pos).copied().collect();
        chart
            .draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))?
            .label(set.label.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], c.stroke_width(3)));
        chart.draw_series(pts.into_iter().map(|p| Circle::new(p, 5, c.filled())))?;
    }
    let f: Vec<(f64, f64)> = front.iter().filter(pos).copied().collect();
    if !f.is_empty() {
        chart
            .draw_series(DashedLineSeries::new(
                f.clone(),
                8,
                5,
                BLACK.stroke_width(2),
            ))?
            .label("Pareto front")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], BLACK.stroke_width(2)));
        chart.draw_series(
            f.into_iter()
                .map(|p| Circle::new(p, 9, BLACK.stroke_width(2))),
        )?;
    }
    if !curves.is_empty() || !front.is_empty() {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .margin(12)
            .label_font((FAMILY, 17))
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .draw()?;
    }
    if !has_data {
        no_data_note(root, chart.plotting_area().get_pixel_range())?;
    }
    Ok(())
}

fn draw_collapse<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    sets: &[PointSet],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let all = || sets.iter().flat_map(|s| finite(&s.points));
    let has_data = all().next().is_some();
    let x = if has_data {
        axis_range(all().map(|p| p.0), true, 0.03)
    } else {
        (0.0, 3.0)
    };
    let y = axis_range(all().map(|p| p.1).chain([0.0, 1.0]), true, 0.08);
    let ax = Axes {
        title,
        x_desc: "z′/hₛ".into(),
        y_desc: "vₜ/vₜ₀".into(),
        x,
        y,
    };
    let mut chart = chart(root, &ax)?;
    scatter(&mut chart, sets)?;
    let x0 = x.0.max(0.0);
    let n = 300;
    let curve: Vec<(f64, f64)> = (0..=n)
        .map(|k| x0 + (x.1 - x0) * k as f64 / n as f64)
        .map(|s| (s, (-s).exp()))
        .filter(|p| p.1 <= y.1 && p.1 >= y.0)
        .collect();
    chart
        .draw_series(LineSeries::new(curve, BLACK.stroke_width(2)))?
        .label("exp(−z′/hₛ)")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], BLACK.stroke_width(2)));
    legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    if !has_data {
        no_data_note(root, chart.plotting_area().get_pixel_range())?;
    }
    Ok(())
}

fn draw_shear_band<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    sets: &[PointSet],
    fit: Option<(f64, f64)>,
    paper: Option<f64>,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let all = || sets.iter().flat_map(|s| finite(&s.points));
    let has_data = all().next().is_some();
    let fit = fit.filter(|(a, _)| a.is_finite());
    let paper = paper.filter(|a| a.is_finite());
    let x = axis_range(all().map(|p| p.0), true, 0.05);
    let y = axis_range(
        all().map(|p| p.1).chain(
            fit.map(|(a, _)| a)
                .into_iter()
                .chain(paper)
                .map(|a| a * x.1)
                .filter(|_| !has_data),
        ),
        true,
        0.1,
    );
    let ax = Axes {
        title,
        x_desc: "|∇h|".into(),
        y_desc: "hₛ/h".into(),
        x,
        y,
    };
    let mut chart = chart(root, &ax)?;
    scatter(&mut chart, sets)?;
    // a |grad h| from 0 to the right edge or the top, whichever comes first.
    let ends = |a: f64| {
        let x0 = x.0.max(0.0);
        let mut x1 = x.1;
        if a > 0.0 && a * x1 > y.1 {
            x1 = y.1 / a;
        } else if a < 0.0 && a * x1 < y.0 {
            x1 = y.0 / a;
        }
        [(x0, a * x0), (x1, a * x1)]
    };
    if let Some(a) = paper {
        let red = RGBColor(214, 39, 40);
        chart
            .draw_series(LineSeries::new(ends(a), red.stroke_width(2)))?
            .label(format!("paper: a = {a}"))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], red.stroke_width(2)));
    }
    if let Some((a, err)) = fit {
        let label = format!("a|∇h|, a = {}", value_pm(a, err, 2));
        chart
            .draw_series(DashedLineSeries::new(ends(a), 10, 6, BLACK.stroke_width(2)))?
            .label(label)
            .legend(|(x, y)| PathElement::new([(x, y), (x + 8, y)], BLACK.stroke_width(2)));
    }
    if !sets.is_empty() || fit.is_some() || paper.is_some() {
        legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    }
    if !has_data {
        no_data_note(root, chart.plotting_area().get_pixel_range())?;
    }
    Ok(())
}

fn draw_sweep<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, f: &SweepFigure<'_>) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let has_data = finite(f.runs).next().is_some();
    let xs = || {
        finite(f.runs)
            .map(|p| p.0)
            .chain(f.means.iter().map(|m| m.0))
    };
    let x = axis_range(xs(), false, 0.08);
    let band = f.reference.as_ref().map(|r| {
        let e = r.err.unwrap_or(0.0);
        (r.value - e, r.value + e)
    });
    let y = axis_range(
        finite(f.runs)
            .map(|p| p.1)
            .chain(f.means.iter().flat_map(|m| {
                let e = if m.2.is_finite() { m.2 } else { 0.0 };
                [m.1 - e, m.1 + e]
            }))
            .chain(band.into_iter().flat_map(|(lo, hi)| [lo, hi])),
        true,
        0.1,
    );
    let ax = Axes {
        title: f.title,
        x_desc: f.x_desc.into(),
        y_desc: f.y_desc.into(),
        x,
        y,
    };
    let mut chart = chart(root, &ax)?;
    let red = RGBColor(214, 39, 40);
    if let (Some(r), Some((lo, hi))) = (&f.reference, band) {
        if hi > lo {
            chart.draw_series(std::iter::once(Rectangle::new(
                [(x.0, lo), (x.1, hi)],
                red.mix(0.12).filled(),
            )))?;
        }
        chart
            .draw_series(DashedLineSeries::new(
                [(x.0, r.value), (x.1, r.value)],
                10,
                6,
                red.stroke_width(2),
            ))?
            .label(r.label.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], red.stroke_width(2)));
    }
    let grey = RGBColor(127, 127, 127);
    chart
        .draw_series(finite(f.runs).map(|p| Circle::new(p, 4, grey.stroke_width(1))))?
        .label("runs")
        .legend(move |(x, y)| Circle::new((x + 8, y), 4, grey.stroke_width(1)));
    let means: Vec<(f64, f64, f64)> = f
        .means
        .iter()
        .copied()
        .filter(|m| m.0.is_finite() && m.1.is_finite())
        .collect();
    for m in &means {
        if m.2.is_finite() && m.2 > 0.0 {
            chart.draw_series(std::iter::once(PathElement::new(
                [(m.0, m.1 - m.2), (m.0, m.1 + m.2)],
                BLACK.stroke_width(2),
            )))?;
        }
    }
    chart
        .draw_series(
            means
                .iter()
                .map(|m| Circle::new((m.0, m.1), 6, BLACK.filled())),
        )?
        .label("mean ± s.e.")
        .legend(|(x, y)| Circle::new((x + 8, y), 5, BLACK.filled()));
    legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    if !has_data {
        no_data_note(root, chart.plotting_area().get_pixel_range())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_fixed_label_character_is_in_the_embedded_font() {
        use ab_glyph::{Font, FontRef};
        let font = FontRef::try_from_slice(FONT).unwrap();
        let texts = [
            "|∇h| [mm/s] μ = 0.28 ± (fixed) v_vib z′/hₛ vₜ/vₜ₀ exp(−z′/hₛ) a|∇h| hₛ/h",
            "v̄ₜ c₀ no data r = 10 mm t = 0.5 s NDT model 0123456789.,-",
        ];
        for c in texts
            .iter()
            .flat_map(|t| t.chars())
            .filter(|c| !c.is_whitespace())
        {
            assert_ne!(
                font.glyph_id(c).0,
                0,
                "{c:?} (U+{:04X}) has no glyph",
                c as u32
            );
        }
    }

    #[test]
    fn ranges_survive_empty_equal_and_nan_data() {
        assert_eq!(axis_range(std::iter::empty(), true, 0.1), (0.0, 1.0));
        assert_eq!(axis_range([f64::NAN].into_iter(), false, 0.1), (0.0, 1.0));
        let (lo, hi) = axis_range([2.0, 2.0].into_iter(), false, 0.1);
        assert!(lo < 2.0 && hi > 2.0);
        let (lo, hi) = axis_range([0.0, 0.0].into_iter(), true, 0.1);
        assert!(lo < 0.0 && hi > 0.0);
        assert_eq!(axis_range([1.0, 3.0].into_iter(), true, 0.1), (0.0, 3.3));
        let (lo, hi) = axis_range([-1.0, 3.0, f64::INFINITY].into_iter(), false, 0.1);
        assert!((lo + 1.4).abs() < 1e-12 && (hi - 3.4).abs() < 1e-12);
    }

    #[test]
    fn fit_values_are_rounded_to_their_error() {
        assert_eq!(value_pm(0.0681, 0.0031, 3), "0.068 ± 0.003");
        assert_eq!(value_pm(0.2812, 0.012, 2), "0.281 ± 0.012");
        assert_eq!(value_pm(2.4133, 0.05, 2), "2.41 ± 0.05");
        assert_eq!(value_pm(0.11, f64::NAN, 3), "0.110");
    }

    #[test]
    fn the_ndt_curve_diverges_at_mu() {
        let c = NdtCurve {
            c: 0.068,
            c_err: 0.0,
            mu: 0.28,
            mu_err: None,
            v_vib: 0.05,
        };
        assert_eq!(c.velocity(0.0), 0.0);
        let s = 0.1;
        let want = 0.068 * 0.05 / (0.28 * 0.28) * s / (1.0 - (s / 0.28_f64).powi(2));
        assert!((c.velocity(s) - want).abs() < 1e-15);
        assert!(c.velocity(0.2799) > 1.0);
        assert!(c.velocity(0.28).is_nan() && c.velocity(0.3).is_nan());
    }

    #[test]
    fn lines_break_at_nan() {
        let r = runs(&[
            (0.0, 1.0),
            (1.0, f64::NAN),
            (2.0, 1.0),
            (3.0, 2.0),
            (f64::NAN, 0.0),
        ]);
        assert_eq!(r, vec![vec![(0.0, 1.0)], vec![(2.0, 1.0), (3.0, 2.0)]]);
        assert!(runs(&[(f64::NAN, 1.0)]).is_empty());
    }
}
