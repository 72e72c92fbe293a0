//! `tactile-train report --out DIR`: the evaluation's figures and its claims table.
//!
//! The paper's evaluation (section IV) has three figures, and this module draws our version of
//! each from plain data that the evaluation fills in:
//!
//! - [`LATENT_XY_PNG`] from a [`LatentMap`]: the x-y dimensions of the latent embedding learnt
//!   by the network MDS, each point coloured (and each cluster labelled) by the BioTac electrode
//!   of maximum activation ("x-y dimensions of latent space embedding by MDS").
//! - [`CHAIN_NMSE_PNG`] from [`ChainCurves`]: NMSE against the length of the chained forward
//!   dynamics prediction, one line per ablation (LatStruct/noLatStruct × IDloss/noIDloss), on a
//!   logarithmic NMSE axis when the values span a decade or more.
//! - [`ID_COSINE_PNG`] from [`CosineBars`]: the weighted average cosine distance of the inverse
//!   dynamics, grouped by setting (fwddynpred, AEpred, fwddynpred vs AEpred), one pair of bars
//!   (rotational solid, translational light) per method (LL, NG, NJ, NJ_noID).
//!
//! [`write_markdown`] writes [`REPORT_MD`]: a title, introductory lines, the table of the
//! paper's claims against ours, links to the figures, and any further tables.
//! [`write_report`] does all of it.
//!
//! The figures are PNG bitmaps drawn with `plotters` in pure Rust; their text uses DejaVu Sans
//! embedded in the binary (`trainer/assets/`, licence beside it), so nothing depends on the
//! fonts or font libraries of the machine. Every file is written to a temporary name in its
//! directory and then renamed, so a file under a final name is never half written. Non-finite
//! values are left out of a figure and counted (in its legend and in the report); a figure
//! with nothing left to draw is an error that names the file.

use std::fs;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// File name of the latent x-y scatter in the report directory.
pub const LATENT_XY_PNG: &str = "latent_xy.png";
/// File name of the chained-prediction NMSE figure in the report directory.
pub const CHAIN_NMSE_PNG: &str = "chain_nmse.png";
/// File name of the inverse dynamics cosine distance figure in the report directory.
pub const ID_COSINE_PNG: &str = "id_cosine.png";
/// File name of the markdown report in the report directory.
pub const REPORT_MD: &str = "report.md";
use tactile_core::N_ELECTRODES;

/// One tactile sample's place in the latent space.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatentPoint {
    /// First latent coordinate.
    pub x: f64,
    /// Second latent coordinate.
    pub y: f64,
    /// Index (0-based, below [`N_ELECTRODES`]) of the electrode of maximum activation; the
    /// figure names it `E1` to `E19` (index + 1), as the BioTac's documentation does.
    pub electrode: u8,
}

/// The latent x-y embedding of the demonstration data: the points of [`LATENT_XY_PNG`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LatentMap {
    /// The points, in any order.
    pub points: Vec<LatentPoint>,
}

/// One model's NMSE against the length of the chained forward dynamics prediction.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ChainCurve {
    /// Legend text, e.g. `"LatStruct IDloss"`.
    pub label: String,
    /// NMSE (averaged over latent dimensions) for chain lengths 1, 2, …: index 0 is length 1.
    pub nmse: Vec<f64>,
}

/// The lines of [`CHAIN_NMSE_PNG`], one per ablation.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ChainCurves {
    /// The curves, drawn and listed in this order.
    pub curves: Vec<ChainCurve>,
}

/// One inverse dynamics method's cosine distances in one setting.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CosineBar {
    /// Method name, e.g. `"LL"`, `"NG"`, `"NJ"`, `"NJ_noID"`; a method keeps its colour across
    /// groups.
    pub method: String,
    /// Weighted average cosine distance of the rotational part of the action.
    pub rotational: f64,
    /// Weighted average cosine distance of the translational part of the action.
    pub translational: f64,
}

/// One group of bars of [`ID_COSINE_PNG`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CosineGroup {
    /// The setting, e.g. `"fwddynpred"`, `"AEpred"`, `"fwddynpred vs AEpred"`.
    pub setting: String,
    /// The methods' bars, drawn left to right in this order.
    pub bars: Vec<CosineBar>,
}

/// The bar groups of [`ID_COSINE_PNG`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CosineBars {
    /// The groups, drawn left to right in this order.
    pub groups: Vec<CosineGroup>,
}

/// One row of the report's table of claims: what the paper says against what we measured.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Claim {
    /// The claim, e.g. "AE reconstruction NMSE below 0.25 on every split".
    pub claim: String,
    /// The paper's figure or statement.
    pub paper: String,
    /// Our figure.
    pub ours: String,
    /// Whether ours bears the claim out; `None` where that cannot be judged (shown as `n/a`).
    pub holds: Option<bool>,
}

/// A further table of the markdown report.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Table {
    /// Heading above the table.
    pub title: String,
    /// Column names; must not be empty.
    pub header: Vec<String>,
    /// Rows, each with exactly as many cells as `header`.
    pub rows: Vec<Vec<String>>,
}

/// Everything [`write_report`] writes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Report {
    /// Title of the markdown report.
    pub title: String,
    /// Paragraphs under the title (markdown, written as given, one paragraph each).
    pub intro: Vec<String>,
    /// Data of [`LATENT_XY_PNG`].
    pub latent: LatentMap,
    /// Data of [`CHAIN_NMSE_PNG`].
    pub chains: ChainCurves,
    /// Data of [`ID_COSINE_PNG`].
    pub cosine: CosineBars,
    /// Rows of the claims table.
    pub claims: Vec<Claim>,
    /// Further tables, after the figures.
    pub tables: Vec<Table>,
}

/// What writing one figure did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Figure {
    /// Where it was written.
    pub path: PathBuf,
    /// Values drawn (points, curve points or bars).
    pub drawn: usize,
    /// Non-finite values left out.
    pub skipped: usize,
}

/// Why a report file could not be written; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The figure would have no data: empty input, or nothing finite in it.
    #[error("{}: nothing to plot: {reason}", path.display())]
    NoData {
        /// The file that was not written.
        path: PathBuf,
        /// What was missing.
        reason: String,
    },
    /// The input is malformed (e.g. an electrode index out of range, a ragged table).
    #[error("{}: invalid input: {reason}", path.display())]
    InvalidData {
        /// The file that was not written.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
    /// Drawing failed inside the plotting library.
    #[error("{}: drawing failed: {reason}", path.display())]
    Draw {
        /// The file that was not written.
        path: PathBuf,
        /// The plotting library's message.
        reason: String,
    },
    /// PNG encoding failed.
    #[error("{}: PNG encoding failed: {source}", path.display())]
    Encode {
        /// The file that was not written.
        path: PathBuf,
        /// The encoder's error.
        source: png::EncodingError,
    },
    /// A file system operation failed.
    #[error("{}: {op}: {source}", path.display())]
    Io {
        /// The file or directory concerned.
        path: PathBuf,
        /// What was being done, e.g. "create directory".
        op: &'static str,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The embedded font could not be parsed (a corrupt build).
    #[error("{}: the embedded DejaVu Sans font could not be loaded", path.display())]
    Font {
        /// The file that was not written.
        path: PathBuf,
    },
}

/// Write every figure and the markdown report into `dir` (created if missing), returning the
/// paths written: [`LATENT_XY_PNG`], [`CHAIN_NMSE_PNG`], [`ID_COSINE_PNG`], [`REPORT_MD`].
///
/// All three figures are drawn in memory before anything is written, so bad input (see
/// [`ReportError`]) leaves `dir` as it was. Counts of non-finite values left out of a figure
/// are added to the report's introduction and logged.
pub fn write_report(dir: &Path, r: &Report) -> Result<Vec<PathBuf>, ReportError> {
    let latent = render_latent_xy(&dir.join(LATENT_XY_PNG), &r.latent)?;
    let chains = render_chain_nmse(&dir.join(CHAIN_NMSE_PNG), &r.chains)?;
    let cosine = render_id_cosine(&dir.join(ID_COSINE_PNG), &r.cosine)?;
    check_tables(&dir.join(REPORT_MD), &r.tables)?;
    create_dir(dir)?;
    let mut intro = r.intro.clone();
    let mut written = Vec::with_capacity(4);
    for (rendered, what) in [
        (latent, "latent points"),
        (chains, "NMSE values"),
        (cosine, "cosine distances"),
    ] {
        let fig = rendered.write()?;
        if fig.skipped > 0 {
            let name = file_name(&fig.path);
            tracing::warn!(file = %fig.path.display(), skipped = fig.skipped, "non-finite {what} left out");
            intro.push(format!(
                "{name}: {} non-finite {what} left out ({} drawn).",
                fig.skipped, fig.drawn
            ));
        }
        written.push(fig.path);
    }
    written.push(write_markdown(dir, &r.title, &intro, &r.claims, &r.tables)?);
    Ok(written)
}

/// Draw [`LATENT_XY_PNG`] into `dir` (which must exist).
pub fn write_latent_xy(dir: &Path, map: &LatentMap) -> Result<Figure, ReportError> {
    render_latent_xy(&dir.join(LATENT_XY_PNG), map)?.write()
}

/// Draw [`CHAIN_NMSE_PNG`] into `dir` (which must exist).
pub fn write_chain_nmse(dir: &Path, chains: &ChainCurves) -> Result<Figure, ReportError> {
    render_chain_nmse(&dir.join(CHAIN_NMSE_PNG), chains)?.write()
}

/// Draw [`ID_COSINE_PNG`] into `dir` (which must exist).
pub fn write_id_cosine(dir: &Path, bars: &CosineBars) -> Result<Figure, ReportError> {
    render_id_cosine(&dir.join(ID_COSINE_PNG), bars)?.write()
}

/// Write [`REPORT_MD`] into `dir` (created if missing) and return its path.
///
/// The report has `title` as its heading, `intro_lines` under it (markdown as given, each its
/// own paragraph), the claims table `| claim | paper | ours | holds |` (holds: `yes`, `no` or
/// `n/a`), the figures among [`LATENT_XY_PNG`], [`CHAIN_NMSE_PNG`] and [`ID_COSINE_PNG`] that
/// exist in `dir`, each with its caption, then `extra_tables`. Table cells are escaped (`|`,
/// line breaks).
pub fn write_markdown(
    dir: &Path,
    title: &str,
    intro_lines: &[String],
    claims: &[Claim],
    extra_tables: &[Table],
) -> Result<PathBuf, ReportError> {
    let path = dir.join(REPORT_MD);
    check_tables(&path, extra_tables)?;
    create_dir(dir)?;
    let mut md = String::new();
    md.push_str(&format!("# {}\n\n", one_line(title)));
    for line in intro_lines {
        md.push_str(line);
        md.push_str("\n\n");
    }
    md.push_str("## Claims\n\n");
    if claims.is_empty() {
        md.push_str("No claims were checked.\n\n");
    } else {
        md.push_str(&table_row(["claim", "paper", "ours", "holds"]));
        md.push_str("| --- | --- | --- | --- |\n");
        for c in claims {
            let holds = match c.holds {
                Some(true) => "yes",
                Some(false) => "no",
                None => "n/a",
            };
            md.push_str(&table_row([
                c.claim.as_str(),
                c.paper.as_str(),
                c.ours.as_str(),
                holds,
            ]));
        }
        md.push('\n');
    }
    let figures: Vec<_> = FIGURES
        .iter()
        .filter(|(name, _, _)| dir.join(name).is_file())
        .collect();
    if !figures.is_empty() {
        md.push_str("## Figures\n\n");
        for (name, heading, caption) in figures {
            md.push_str(&format!(
                "### {heading}\n\n![{heading}]({name})\n\n*{caption}*\n\n"
            ));
        }
    }
    for t in extra_tables {
        md.push_str(&format!("## {}\n\n", one_line(&t.title)));
        md.push_str(&table_row(t.header.iter().map(String::as_str)));
        md.push_str(&format!("|{}\n", " --- |".repeat(t.header.len())));
        for row in &t.rows {
            md.push_str(&table_row(row.iter().map(String::as_str)));
        }
        md.push('\n');
    }
    write_atomic(&path, md.as_bytes())?;
    Ok(path)
}

/// The figures the markdown links: file, heading, caption (after the paper's).
const FIGURES: [(&str, &str, &str); 3] = [
    (
        LATENT_XY_PNG,
        "Latent space embedding (MDS)",
        "x-y dimensions of the latent space embedding by MDS, coloured and labelled by the \
         electrode of maximum activation.",
    ),
    (
        CHAIN_NMSE_PNG,
        "Latent forward dynamics: chained prediction",
        "NMSE vs. the length of chained forward dynamics prediction, averaged over latent space \
         dimensions, on the test set.",
    ),
    (
        ID_COSINE_PNG,
        "Inverse dynamics",
        "Average cosine distance of rotational and translational inverse dynamics, weighted by \
         the norm of the ground truth.",
    ),
];

// ---------------------------------------------------------------------------------------------
// Markdown helpers

fn one_line(s: &str) -> String {
    s.split(['\r', '\n'])
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

fn table_cell(s: &str) -> String {
    let cell = s
        .trim()
        .replace('\\', "\\\\")
        .replace('|', "\\|")
        .replace("\r\n", "<br>")
        .replace(['\n', '\r'], "<br>");
    if cell.is_empty() {
        " ".to_owned()
    } else {
        cell
    }
}

fn table_row<'a>(cells: impl IntoIterator<Item = &'a str>) -> String {
    let mut row = String::from("|");
    for c in cells {
        row.push(' ');
        row.push_str(&table_cell(c));
        row.push_str(" |");
    }
    row.push('\n');
    row
}

fn check_tables(path: &Path, tables: &[Table]) -> Result<(), ReportError> {
    for t in tables {
        if t.header.is_empty() {
            return Err(ReportError::InvalidData {
                path: path.to_owned(),
                reason: format!("table {:?} has no columns", t.title),
            });
        }
        if let Some((i, row)) = t
            .rows
            .iter()
            .enumerate()
            .find(|(_, r)| r.len() != t.header.len())
        {
            return Err(ReportError::InvalidData {
                path: path.to_owned(),
                reason: format!(
                    "table {:?}: row {} has {} cells, the header {}",
                    t.title,
                    i + 1,
                    row.len(),
                    t.header.len()
                ),
            });
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Files

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

fn create_dir(dir: &Path) -> Result<(), ReportError> {
    fs::create_dir_all(dir).map_err(|source| ReportError::Io {
        path: dir.to_owned(),
        op: "create directory",
        source,
    })
}

/// Write `bytes` to a temporary file beside `path`, flush it to disk and rename it to `path`.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ReportError> {
    crate::files::write_atomic_io(path, bytes).map_err(|source| ReportError::Io {
        path: path.to_owned(),
        op: "write (atomically)",
        source,
    })
}

/// A figure drawn in memory, PNG-encoded, not yet written.
struct Rendered {
    path: PathBuf,
    png: Vec<u8>,
    drawn: usize,
    skipped: usize,
}

impl Rendered {
    fn write(self) -> Result<Figure, ReportError> {
        write_atomic(&self.path, &self.png)?;
        Ok(Figure {
            path: self.path,
            drawn: self.drawn,
            skipped: self.skipped,
        })
    }
}

// ---------------------------------------------------------------------------------------------
// Drawing

/// The font family name the embedded font is registered under (plotters' sans-serif).
pub(crate) const FONT: &str = "sans-serif";
static FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

fn register_font(path: &Path) -> Result<(), ReportError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(ReportError::Font {
            path: path.to_owned(),
        })
    }
}

pub(crate) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// Draw a `w`×`h` figure with `draw` and encode it as PNG.
pub(crate) fn render(
    path: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(&Area<'_>) -> Result<(), String>,
) -> Result<Vec<u8>, ReportError> {
    register_font(path)?;
    let mut rgb = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        let drawn = root
            .fill(&WHITE)
            .map_err(|e| e.to_string())
            .and_then(|()| draw(&root))
            .and_then(|()| root.present().map_err(|e| e.to_string()));
        drawn.map_err(|reason| ReportError::Draw {
            path: path.to_owned(),
            reason,
        })?;
    }
    let encode_err = |source| ReportError::Encode {
        path: path.to_owned(),
        source,
    };
    let mut png_bytes = Vec::new();
    let mut enc = png::Encoder::new(&mut png_bytes, w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().map_err(encode_err)?;
    writer.write_image_data(&rgb).map_err(encode_err)?;
    writer.finish().map_err(encode_err)?;
    Ok(png_bytes)
}

fn draw_err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Kelly's colours of maximum contrast (without white), one per electrode.
const ELECTRODE_COLOURS: [RGBColor; N_ELECTRODES] = [
    RGBColor(0x22, 0x22, 0x22),
    RGBColor(0xF3, 0xC3, 0x00),
    RGBColor(0x87, 0x56, 0x92),
    RGBColor(0xF3, 0x84, 0x00),
    RGBColor(0xA1, 0xCA, 0xF1),
    RGBColor(0xBE, 0x00, 0x32),
    RGBColor(0xC2, 0xB2, 0x80),
    RGBColor(0x84, 0x84, 0x82),
    RGBColor(0x00, 0x88, 0x56),
    RGBColor(0xE6, 0x8F, 0xAC),
    RGBColor(0x00, 0x67, 0xA5),
    RGBColor(0xF9, 0x93, 0x79),
    RGBColor(0x60, 0x4E, 0x97),
    RGBColor(0xF6, 0xA6, 0x00),
    RGBColor(0xB3, 0x44, 0x6C),
    RGBColor(0xDC, 0xD3, 0x00),
    RGBColor(0x88, 0x2D, 0x17),
    RGBColor(0x8D, 0xB6, 0x00),
    RGBColor(0x65, 0x45, 0x22),
];

/// Tableau 10, for curves and methods (cycled past ten).
const SERIES_COLOURS: [RGBColor; 10] = [
    RGBColor(0x1F, 0x77, 0xB4),
    RGBColor(0xD6, 0x27, 0x28),
    RGBColor(0x2C, 0xA0, 0x2C),
    RGBColor(0xFF, 0x7F, 0x0E),
    RGBColor(0x94, 0x67, 0xBD),
    RGBColor(0x8C, 0x56, 0x4B),
    RGBColor(0xE3, 0x77, 0xC2),
    RGBColor(0x7F, 0x7F, 0x7F),
    RGBColor(0xBC, 0xBD, 0x22),
    RGBColor(0x17, 0xBE, 0xCF),
];

fn series_colour(i: usize) -> RGBColor {
    SERIES_COLOURS[i % SERIES_COLOURS.len()]
}

/// `c` blended towards white by `t` (0: `c`, 1: white).
fn lighten(c: RGBColor, t: f64) -> RGBColor {
    let l = |v: u8| (f64::from(v) + (255.0 - f64::from(v)) * t).round() as u8;
    RGBColor(l(c.0), l(c.1), l(c.2))
}

/// Padded axis range around `lo..hi`, never empty.
fn padded(lo: f64, hi: f64, frac: f64) -> Range<f64> {
    let span = hi - lo;
    if span > 0.0 {
        (lo - span * frac)..(hi + span * frac)
    } else {
        let d = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        (lo - d)..(hi + d)
    }
}

/// Compact tick label: plain decimals in 1e-3..1e4, otherwise scientific.
fn fmt_tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".to_owned()
    } else if (1e-3..1e4).contains(&a) {
        let s = format!("{v:.4}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        if s == "-0" {
            "0".to_owned()
        } else {
            s.to_owned()
        }
    } else {
        let s = format!("{v:.2e}");
        match s.split_once('e') {
            Some((m, e)) => {
                let m = m.trim_end_matches('0').trim_end_matches('.');
                format!("{m}e{e}")
            }
            None => s,
        }
    }
}

/// Whether a positive axis from `lo` to `hi` should be logarithmic: it spans a decade or more.
fn wants_log_axis(lo: f64, hi: f64) -> bool {
    lo > 0.0 && hi.is_finite() && hi / lo >= 10.0
}

/// Legend marker kinds.
#[derive(Clone, Copy)]
enum Mark {
    Dot(RGBColor),
    Line(RGBColor, usize),
    Bar { colour: RGBColor, light: bool },
}

/// Run `$body` with `$shape` bound to a closure making the `$k`-th marker shape (cycled), of
/// radius about `$r` pixels around the origin, for use as `EmptyElement::at(p) + $shape()`.
/// (A macro since each shape is its own type.)
macro_rules! with_marker {
    ($k:expr, $r:expr, $colour:expr, |$shape:ident| $body:expr) => {{
        let colour: RGBColor = $colour;
        let fill = colour.filled();
        let r: i32 = $r;
        match $k % 5 {
            0 => {
                let $shape = || Circle::new((0, 0), r, fill);
                $body
            }
            1 => {
                let $shape = || TriangleMarker::new((0, 0), r + 1, fill);
                $body
            }
            2 => {
                let $shape = || Rectangle::new([(-r, -r), (r, r)], fill);
                $body
            }
            3 => {
                let $shape =
                    || Polygon::new(vec![(0, -r - 1), (r + 1, 0), (0, r + 1), (-r - 1, 0)], fill);
                $body
            }
            _ => {
                let $shape = || Cross::new((0, 0), r, colour.stroke_width(2));
                $body
            }
        }
    }};
}

/// Draw a legend (title, then one row per entry, labels cut to fit) into `area`, and `note`
/// (if any) at its bottom.
fn draw_legend(
    area: &Area<'_>,
    title: &str,
    entries: &[(String, Mark)],
    note: Option<&str>,
) -> Result<(), String> {
    let title_style = (FONT, 17).into_font().color(&BLACK);
    let text_style = (FONT, 15).into_font().color(&BLACK);
    let (w, h) = area.dim_in_pixel();
    let (w, h) = (w as i32, h as i32);
    let row = ((h - 40) / entries.len().max(1) as i32).clamp(12, 26);
    let mut y = 8;
    for line in title.lines() {
        area.draw(&Text::new(line.to_owned(), (8, y), title_style.clone()))
            .map_err(draw_err)?;
        y += 20;
    }
    y += 8;
    for (label, mark) in entries {
        let cy = y + row / 2;
        match *mark {
            Mark::Dot(c) => area
                .draw(&Circle::new((22, cy), 5, c.filled()))
                .map_err(draw_err)?,
            Mark::Line(c, k) => {
                area.draw(&PathElement::new(
                    vec![(8, cy), (36, cy)],
                    c.stroke_width(2),
                ))
                .map_err(draw_err)?;
                with_marker!(k, 4, c, |shape| area
                    .draw(&(EmptyElement::at((22, cy)) + shape()))
                    .map_err(draw_err)?);
            }
            Mark::Bar { colour, light } => {
                let rect = [(10, cy - 7), (34, cy + 7)];
                let fill = if light { lighten(colour, 0.6) } else { colour };
                area.draw(&Rectangle::new(rect, fill.filled()))
                    .map_err(draw_err)?;
                area.draw(&Rectangle::new(rect, colour.stroke_width(1)))
                    .map_err(draw_err)?;
            }
        }
        let style = text_style.pos(Pos::new(HPos::Left, VPos::Center));
        let label = fit_text(area, label, &style, w - 52);
        area.draw(&Text::new(label, (44, cy), style))
            .map_err(draw_err)?;
        y += row;
        if y > h - row / 2 {
            break;
        }
    }
    if let Some(note) = note {
        let style = (FONT, 14).into_font().color(&RGBColor(0xA0, 0x10, 0x10));
        let lines: Vec<_> = note.lines().collect();
        let mut y = h - 12 - 18 * lines.len() as i32;
        for line in lines {
            let line = fit_text(area, line, &style, w - 16);
            area.draw(&Text::new(line, (8, y), style.clone()))
                .map_err(draw_err)?;
            y += 18;
        }
    }
    Ok(())
}

/// `text`, cut and ended with an ellipsis if wider than `max_w` pixels in `style`.
fn fit_text(area: &Area<'_>, text: &str, style: &TextStyle<'_>, max_w: i32) -> String {
    let fits = |t: &str| {
        area.estimate_text_size(t, style)
            .map_or(true, |(tw, _)| tw as i32 <= max_w)
    };
    if fits(text) {
        return text.to_owned();
    }
    let mut chars: Vec<char> = text.chars().collect();
    while !chars.is_empty() {
        chars.pop();
        let cut: String = chars.iter().collect::<String>() + "…";
        if fits(&cut) {
            return cut;
        }
    }
    String::new()
}

/// The legend's note on left-out values, if any were.
fn skip_note(skipped: usize, what: &str) -> Option<String> {
    (skipped > 0).then(|| format!("{skipped} non-finite {what}\nleft out"))
}

const LEGEND_W: u32 = 240;

fn render_latent_xy(path: &Path, map: &LatentMap) -> Result<Rendered, ReportError> {
    if map.points.is_empty() {
        return Err(ReportError::NoData {
            path: path.to_owned(),
            reason: "the latent map has no points".to_owned(),
        });
    }
    if let Some(p) = map
        .points
        .iter()
        .find(|p| usize::from(p.electrode) >= N_ELECTRODES)
    {
        return Err(ReportError::InvalidData {
            path: path.to_owned(),
            reason: format!(
                "electrode index {} out of range (0..{N_ELECTRODES})",
                p.electrode
            ),
        });
    }
    let pts: Vec<_> = map
        .points
        .iter()
        .filter(|p| p.x.is_finite() && p.y.is_finite())
        .collect();
    let skipped = map.points.len() - pts.len();
    if pts.is_empty() {
        return Err(ReportError::NoData {
            path: path.to_owned(),
            reason: format!("all {skipped} latent points are non-finite"),
        });
    }
    let mut per: Vec<Vec<(f64, f64)>> = vec![Vec::new(); N_ELECTRODES];
    for p in &pts {
        per[usize::from(p.electrode)].push((p.x, p.y));
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in &pts {
        x0 = x0.min(p.x);
        x1 = x1.max(p.x);
        y0 = y0.min(p.y);
        y1 = y1.max(p.y);
    }
    let (w, h) = (1100u32, 800u32);
    // Equal scales on both axes (the embedding approximates geodesic distances): widen the
    // shorter range to the approximate plotting area's aspect ratio.
    let (pw, ph) = (f64::from(w - LEGEND_W - 100), f64::from(h - 120));
    let (xr, yr) = (padded(x0, x1, 0.05), padded(y0, y1, 0.05));
    let (sx, sy) = (xr.end - xr.start, yr.end - yr.start);
    let scale = (sx / pw).max(sy / ph);
    let grow = |r: Range<f64>, want: f64| {
        let c = (r.start + r.end) / 2.0;
        (c - want / 2.0)..(c + want / 2.0)
    };
    let (xr, yr) = (grow(xr, scale * pw), grow(yr, scale * ph));
    let png = render(path, (w, h), |root| {
        let (plot, legend) = root.split_horizontally(w - LEGEND_W);
        let mut chart = ChartBuilder::on(&plot)
            .caption(
                "x-y dimensions of the latent space embedding (MDS)",
                (FONT, 22),
            )
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(65)
            .build_cartesian_2d(xr.clone(), yr.clone())
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc("latent x")
            .y_desc("latent y")
            .x_label_formatter(&|v| fmt_tick(*v))
            .y_label_formatter(&|v| fmt_tick(*v))
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 17))
            .light_line_style(RGBColor(246, 246, 246))
            .draw()
            .map_err(draw_err)?;
        for (e, pts) in per.iter().enumerate() {
            let style = ELECTRODE_COLOURS[e].mix(0.7).filled();
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 3, style)))
                .map_err(draw_err)?;
        }
        // Label each electrode's cluster at its mean, in black on a white halo.
        for (e, pts) in per.iter().enumerate() {
            if pts.is_empty() {
                continue;
            }
            let n = pts.len() as f64;
            let c = (
                pts.iter().map(|p| p.0).sum::<f64>() / n,
                pts.iter().map(|p| p.1).sum::<f64>() / n,
            );
            let label = format!("E{}", e + 1);
            let style = |col: &RGBColor| {
                (FONT, 18)
                    .into_font()
                    .color(col)
                    .pos(Pos::new(HPos::Center, VPos::Center))
            };
            for (dx, dy) in [(-1, -1), (1, -1), (-1, 1), (1, 1), (0, 2), (0, -2)] {
                chart
                    .draw_series(std::iter::once(
                        EmptyElement::at(c) + Text::new(label.clone(), (dx, dy), style(&WHITE)),
                    ))
                    .map_err(draw_err)?;
            }
            chart
                .draw_series(std::iter::once(
                    EmptyElement::at(c) + Text::new(label.clone(), (0, 0), style(&BLACK)),
                ))
                .map_err(draw_err)?;
        }
        let entries: Vec<_> = per
            .iter()
            .enumerate()
            .filter(|(_, p)| !p.is_empty())
            .map(|(e, p)| {
                (
                    format!("E{} (n={})", e + 1, p.len()),
                    Mark::Dot(ELECTRODE_COLOURS[e]),
                )
            })
            .collect();
        let note = skip_note(skipped, "points");
        draw_legend(
            &legend,
            "electrode of\nmax. activation",
            &entries,
            note.as_deref(),
        )
    })?;
    Ok(Rendered {
        path: path.to_owned(),
        png,
        drawn: pts.len(),
        skipped,
    })
}

/// A chain curve split into runs of finite values, with its chain lengths as x.
struct ChainLine {
    label: String,
    segments: Vec<Vec<(f64, f64)>>,
}

fn render_chain_nmse(path: &Path, chains: &ChainCurves) -> Result<Rendered, ReportError> {
    if chains.curves.is_empty() {
        return Err(ReportError::NoData {
            path: path.to_owned(),
            reason: "there are no chain NMSE curves".to_owned(),
        });
    }
    let (mut drawn, mut skipped, mut max_len) = (0usize, 0usize, 0usize);
    let (mut lo, mut hi) = (f64::MAX, f64::MIN);
    let mut lines = Vec::with_capacity(chains.curves.len());
    for (i, c) in chains.curves.iter().enumerate() {
        let mut segments = Vec::new();
        let mut run = Vec::new();
        for (k, &v) in c.nmse.iter().enumerate() {
            if v.is_finite() {
                run.push(((k + 1) as f64, v));
                lo = lo.min(v);
                hi = hi.max(v);
                drawn += 1;
                max_len = max_len.max(k + 1);
            } else {
                skipped += 1;
                if !run.is_empty() {
                    segments.push(std::mem::take(&mut run));
                }
            }
        }
        if !run.is_empty() {
            segments.push(run);
        }
        let label = if c.label.trim().is_empty() {
            format!("curve {}", i + 1)
        } else {
            one_line(&c.label)
        };
        lines.push(ChainLine { label, segments });
    }
    if drawn == 0 {
        return Err(ReportError::NoData {
            path: path.to_owned(),
            reason: if skipped == 0 {
                "every chain NMSE curve is empty".to_owned()
            } else {
                format!("all {skipped} chain NMSE values are non-finite")
            },
        });
    }
    let xr = 0.7..(max_len as f64 + 0.3);
    let text = "NMSE vs. length of chained forward dynamics prediction (test set)";
    let log = wants_log_axis(lo, hi);
    let png = render(path, (1100, 650), |root| {
        let (plot, legend) = root.split_horizontally(1100 - LEGEND_W);
        if log {
            let yr = (lo / 1.5..hi * 1.5).log_scale();
            draw_chain_chart(&plot, &lines, xr, yr, max_len, text, "NMSE (log scale)")?;
        } else {
            let yr = padded(lo.min(0.0), hi, 0.08);
            let yr = if lo >= 0.0 { 0.0..yr.end } else { yr };
            draw_chain_chart(&plot, &lines, xr, yr, max_len, text, "NMSE")?;
        }
        let entries: Vec<_> = lines
            .iter()
            .enumerate()
            .map(|(i, l)| (l.label.clone(), Mark::Line(series_colour(i), i)))
            .collect();
        let note = skip_note(skipped, "values");
        draw_legend(&legend, "model", &entries, note.as_deref())
    })?;
    Ok(Rendered {
        path: path.to_owned(),
        png,
        drawn,
        skipped,
    })
}

fn draw_chain_chart<Y>(
    plot: &Area<'_>,
    lines: &[ChainLine],
    xr: Range<f64>,
    yr: Y,
    max_len: usize,
    caption: &str,
    y_desc: &str,
) -> Result<(), String>
where
    Y: AsRangedCoord<Value = f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    let mut chart = ChartBuilder::on(plot)
        .caption(caption, (FONT, 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(75)
        .build_cartesian_2d(xr, yr)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("length of chained prediction")
        .y_desc(y_desc)
        .x_labels(max_len.clamp(2, 12))
        .x_label_formatter(&|v| {
            if (v - v.round()).abs() < 1e-6 {
                format!("{}", v.round())
            } else {
                String::new()
            }
        })
        .y_label_formatter(&|v| fmt_tick(*v))
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 17))
        .light_line_style(RGBColor(246, 246, 246))
        .draw()
        .map_err(draw_err)?;
    for (i, line) in lines.iter().enumerate() {
        let colour = series_colour(i);
        for seg in &line.segments {
            chart
                .draw_series(LineSeries::new(seg.iter().copied(), colour.stroke_width(2)))
                .map_err(draw_err)?;
            with_marker!(i, 5, colour, |shape| chart
                .draw_series(seg.iter().map(|&p| EmptyElement::at(p) + shape()))
                .map_err(draw_err)?);
        }
    }
    Ok(())
}

fn render_id_cosine(path: &Path, bars: &CosineBars) -> Result<Rendered, ReportError> {
    let total: usize = bars.groups.iter().map(|g| g.bars.len()).sum();
    if total == 0 {
        return Err(ReportError::NoData {
            path: path.to_owned(),
            reason: if bars.groups.is_empty() {
                "there are no cosine distance groups".to_owned()
            } else {
                "no cosine distance group has any bar".to_owned()
            },
        });
    }
    // Methods in order of first appearance, so each keeps its colour across groups.
    let mut methods: Vec<String> = Vec::new();
    for b in bars.groups.iter().flat_map(|g| &g.bars) {
        let m = one_line(&b.method);
        if !methods.contains(&m) {
            methods.push(m);
        }
    }
    let (mut drawn, mut skipped) = (0usize, 0usize);
    let (mut lo, mut hi) = (0.0f64, 0.0f64);
    for b in bars.groups.iter().flat_map(|g| &g.bars) {
        for v in [b.rotational, b.translational] {
            if v.is_finite() {
                drawn += 1;
                lo = lo.min(v);
                hi = hi.max(v);
            } else {
                skipped += 1;
            }
        }
    }
    if drawn == 0 {
        return Err(ReportError::NoData {
            path: path.to_owned(),
            reason: format!("all {skipped} cosine distances are non-finite"),
        });
    }
    let n_groups = bars.groups.len();
    let yr = {
        let span = if hi > lo { hi - lo } else { 1.0 };
        let top = if hi > 0.0 {
            hi + span * 0.12
        } else {
            span * 0.05
        };
        let bottom = if lo < 0.0 { lo - span * 0.12 } else { 0.0 };
        bottom..top
    };
    let text = "Inverse dynamics: average cosine distance (weighted by ground-truth norm)";
    let settings: Vec<String> = bars.groups.iter().map(|g| one_line(&g.setting)).collect();
    let png = render(path, (1100, 650), |root| {
        let (plot, legend) = root.split_horizontally(1100 - LEGEND_W);
        let xr = 0.0..n_groups as f64;
        let mut chart = ChartBuilder::on(&plot)
            .caption(text, (FONT, 20))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(xr, yr.clone())
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_desc("cosine distance")
            .y_label_formatter(&|v| fmt_tick(*v))
            .label_style((FONT, 16))
            .axis_desc_style((FONT, 17))
            .light_line_style(RGBColor(246, 246, 246))
            .draw()
            .map_err(draw_err)?;
        // Group names under the axis, centred on their groups (drawn on the root area, in
        // backend pixels: plotters puts axis labels only at its own tick values).
        let group_style = (FONT, 17)
            .into_font()
            .color(&BLACK)
            .pos(Pos::new(HPos::Center, VPos::Top));
        for (gi, name) in settings.iter().enumerate() {
            let (px, py) = chart.backend_coord(&(gi as f64 + 0.5, yr.start));
            root.draw(&Text::new(name.clone(), (px, py + 10), group_style.clone()))
                .map_err(draw_err)?;
        }
        let value_style = (FONT, 12)
            .into_font()
            .color(&BLACK)
            .pos(Pos::new(HPos::Center, VPos::Bottom));
        for (gi, g) in bars.groups.iter().enumerate() {
            let slots = g.bars.len().max(1) as f64;
            let slot = 0.84 / slots;
            let bar_w = slot * 0.42;
            for (bi, b) in g.bars.iter().enumerate() {
                let m = one_line(&b.method);
                let mi = methods.iter().position(|x| *x == m).unwrap_or(0);
                let colour = series_colour(mi);
                let left = gi as f64 + 0.08 + bi as f64 * slot + slot * 0.08;
                for (k, v) in [b.rotational, b.translational].into_iter().enumerate() {
                    if !v.is_finite() {
                        continue;
                    }
                    let x0 = left + k as f64 * bar_w;
                    let rect = [(x0, 0.0), (x0 + bar_w, v)];
                    let fill = if k == 0 { colour } else { lighten(colour, 0.6) };
                    chart
                        .draw_series([
                            Rectangle::new(rect, fill.filled()),
                            Rectangle::new(rect, colour.stroke_width(1)),
                        ])
                        .map_err(draw_err)?;
                    let anchor = if v >= 0.0 { VPos::Bottom } else { VPos::Top };
                    let at = (x0 + bar_w / 2.0, v);
                    chart
                        .draw_series(std::iter::once(
                            EmptyElement::at(at)
                                + Text::new(
                                    fmt_tick((v * 1000.0).round() / 1000.0),
                                    (0, if v >= 0.0 { -2 } else { 2 }),
                                    value_style.pos(Pos::new(HPos::Center, anchor)),
                                ),
                        ))
                        .map_err(draw_err)?;
                }
            }
        }
        let mut entries = Vec::new();
        for (mi, m) in methods.iter().enumerate() {
            let colour = series_colour(mi);
            entries.push((
                format!("{m} rotational"),
                Mark::Bar {
                    colour,
                    light: false,
                },
            ));
            entries.push((
                format!("{m} translational"),
                Mark::Bar {
                    colour,
                    light: true,
                },
            ));
        }
        let note = skip_note(skipped, "values");
        draw_legend(&legend, "method, part", &entries, note.as_deref())
    })?;
    Ok(Rendered {
        path: path.to_owned(),
        png,
        drawn,
        skipped,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1A, b'\n'];

    /// Points on rings around 19 centres, like clusters of contact points per electrode.
    fn latent() -> LatentMap {
        let mut points = Vec::new();
        for e in 0..N_ELECTRODES as u8 {
            let a = f64::from(e) * 0.33;
            let (cx, cy) = (a.cos() * (1.0 + f64::from(e) * 0.1), a.sin() * 0.8);
            for k in 0..40 {
                let t = f64::from(k) * 0.7;
                points.push(LatentPoint {
                    x: cx + 0.05 * t.cos() * (1.0 + f64::from(k % 5) * 0.2),
                    y: cy + 0.05 * t.sin(),
                    electrode: e,
                });
            }
        }
        LatentMap { points }
    }

    fn chains() -> ChainCurves {
        let curve = |label: &str, base: f64, growth: f64| ChainCurve {
            label: label.to_owned(),
            nmse: (0..3).map(|k| base * growth.powi(k)).collect(),
        };
        ChainCurves {
            curves: vec![
                curve("LatStruct IDloss", 0.02, 2.0),
                curve("LatStruct noIDloss", 0.01, 2.0),
                curve("noLatStruct IDloss", 0.3, 1.8),
                curve("noLatStruct noIDloss", 0.15, 1.9),
                // Cut to fit the legend; the fifth marker shape.
                curve(
                    "a label far too long for the legend of the figure",
                    0.05,
                    1.5,
                ),
            ],
        }
    }

    fn cosine() -> CosineBars {
        let group = |setting: &str, s: f64| CosineGroup {
            setting: setting.to_owned(),
            bars: [("LL", 0.5), ("NG", 0.35), ("NJ", 0.12), ("NJ_noID", 0.8)]
                .into_iter()
                .map(|(m, v)| CosineBar {
                    method: m.to_owned(),
                    rotational: v * s,
                    translational: v * s * 1.3,
                })
                .collect(),
        };
        CosineBars {
            groups: vec![
                group("fwddynpred", 0.6),
                group("AEpred", 1.0),
                group("fwddynpred vs AEpred", 0.8),
            ],
        }
    }

    fn claims() -> Vec<Claim> {
        vec![
            Claim {
                claim: "AE reconstruction NMSE, every split".to_owned(),
                paper: "< 0.25".to_owned(),
                ours: "0.11 / 0.13 / 0.12".to_owned(),
                holds: Some(true),
            },
            Claim {
                claim: "MDS x-y distance vs geodesic NMSE".to_owned(),
                paper: "< 0.02".to_owned(),
                ours: "0.031".to_owned(),
                holds: Some(false),
            },
            Claim {
                claim: "NJ is the best ID model | pipe".to_owned(),
                paper: "qualitative".to_owned(),
                ours: "see figure".to_owned(),
                holds: None,
            },
        ]
    }

    fn report() -> Report {
        Report {
            title: "Tactile servoing: evaluation".to_owned(),
            intro: vec!["Synthetic data for the report writer's tests.".to_owned()],
            latent: latent(),
            chains: chains(),
            cosine: cosine(),
            claims: claims(),
            tables: vec![Table {
                title: "Splits".to_owned(),
                header: vec!["split".to_owned(), "tuples".to_owned()],
                rows: vec![
                    vec!["train".to_owned(), "8500".to_owned()],
                    vec!["test".to_owned(), "750".to_owned()],
                ],
            }],
        }
    }

    fn check_png(path: &Path) -> (u32, u32) {
        let bytes = fs::read(path).unwrap();
        assert!(
            bytes.len() > 1000,
            "{}: {} bytes",
            path.display(),
            bytes.len()
        );
        assert_eq!(bytes[..8], PNG_SIGNATURE, "{}", path.display());
        let reader = png::Decoder::new(std::io::Cursor::new(bytes))
            .read_info()
            .unwrap();
        let info = reader.info();
        (info.width, info.height)
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<_> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn writes_every_file() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("out").join("report");
        let written = write_report(&dir, &report()).unwrap();
        let expect = [LATENT_XY_PNG, CHAIN_NMSE_PNG, ID_COSINE_PNG, REPORT_MD];
        assert_eq!(written, expect.map(|n| dir.join(n)).to_vec());
        assert_eq!(check_png(&written[0]), (1100, 800));
        assert_eq!(check_png(&written[1]), (1100, 650));
        assert_eq!(check_png(&written[2]), (1100, 650));
        // No temporary files left behind.
        let mut sorted = expect.map(str::to_owned).to_vec();
        sorted.sort();
        assert_eq!(names(&dir), sorted);

        let md = fs::read_to_string(&written[3]).unwrap();
        assert!(md.starts_with("# Tactile servoing: evaluation\n"));
        assert!(md.contains("Synthetic data for the report writer's tests."));
        assert!(md.contains("| claim | paper | ours | holds |\n| --- | --- | --- | --- |\n"));
        assert!(md.contains(
            "| AE reconstruction NMSE, every split | < 0.25 | 0.11 / 0.13 / 0.12 | yes |"
        ));
        assert!(md.contains("| MDS x-y distance vs geodesic NMSE | < 0.02 | 0.031 | no |"));
        assert!(
            md.contains("| NJ is the best ID model \\| pipe | qualitative | see figure | n/a |")
        );
        for name in [LATENT_XY_PNG, CHAIN_NMSE_PNG, ID_COSINE_PNG] {
            assert!(md.contains(&format!("]({name})")), "{name} not linked");
        }
        assert!(md.contains("## Splits\n\n| split | tuples |\n| --- | --- |\n| train | 8500 |\n"));
        assert!(!md.contains("non-finite"));

        // Writing again replaces the files.
        write_report(&dir, &report()).unwrap();
        assert_eq!(names(&dir), sorted);
    }

    #[test]
    fn non_finite_values_are_skipped_and_counted() {
        let tmp = tempfile::tempdir().unwrap();
        let mut r = report();
        r.latent.points[3].x = f64::NAN;
        r.latent.points[7].y = f64::INFINITY;
        r.chains.curves[0].nmse[1] = f64::NAN;
        r.cosine.groups[1].bars[2].translational = f64::NEG_INFINITY;
        write_report(tmp.path(), &r).unwrap();
        let md = fs::read_to_string(tmp.path().join(REPORT_MD)).unwrap();
        let n = r.latent.points.len();
        assert!(md.contains(&format!(
            "latent_xy.png: 2 non-finite latent points left out ({} drawn).",
            n - 2
        )));
        assert!(md.contains("chain_nmse.png: 1 non-finite NMSE values left out (14 drawn)."));
        assert!(md.contains("id_cosine.png: 1 non-finite cosine distances left out (23 drawn)."));

        let fig = write_latent_xy(tmp.path(), &r.latent).unwrap();
        assert_eq!((fig.drawn, fig.skipped), (n - 2, 2));
        let fig = write_chain_nmse(tmp.path(), &r.chains).unwrap();
        assert_eq!((fig.drawn, fig.skipped), (14, 1));
        let fig = write_id_cosine(tmp.path(), &r.cosine).unwrap();
        assert_eq!((fig.drawn, fig.skipped), (23, 1));
    }

    fn no_data(r: &Report, file: &str) {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("report");
        match write_report(&dir, r) {
            Err(e @ ReportError::NoData { .. }) => {
                assert!(e.to_string().contains(file), "{e}");
                assert!(e.to_string().contains("nothing to plot"), "{e}");
            }
            other => panic!("expected NoData for {file}, got {other:?}"),
        }
        assert!(!dir.exists(), "nothing is written when the input is bad");
    }

    #[test]
    fn empty_inputs_are_errors() {
        let mut r = report();
        r.latent.points.clear();
        no_data(&r, LATENT_XY_PNG);

        let mut r = report();
        for p in &mut r.latent.points {
            p.x = f64::NAN;
        }
        no_data(&r, LATENT_XY_PNG);

        let mut r = report();
        r.chains.curves.clear();
        no_data(&r, CHAIN_NMSE_PNG);

        let mut r = report();
        for c in &mut r.chains.curves {
            c.nmse.clear();
        }
        no_data(&r, CHAIN_NMSE_PNG);

        let mut r = report();
        for c in &mut r.chains.curves {
            c.nmse.fill(f64::INFINITY);
        }
        no_data(&r, CHAIN_NMSE_PNG);

        let mut r = report();
        r.cosine.groups.clear();
        no_data(&r, ID_COSINE_PNG);

        let mut r = report();
        for g in &mut r.cosine.groups {
            g.bars.clear();
        }
        no_data(&r, ID_COSINE_PNG);

        let mut r = report();
        for b in r.cosine.groups.iter_mut().flat_map(|g| &mut g.bars) {
            b.rotational = f64::NAN;
            b.translational = f64::NAN;
        }
        no_data(&r, ID_COSINE_PNG);
    }

    #[test]
    fn invalid_inputs_are_errors() {
        let tmp = tempfile::tempdir().unwrap();
        let mut r = report();
        r.latent.points[0].electrode = 19;
        let e = write_report(tmp.path(), &r).unwrap_err();
        assert!(matches!(e, ReportError::InvalidData { .. }), "{e:?}");
        assert!(e.to_string().contains(LATENT_XY_PNG), "{e}");

        let mut r = report();
        r.tables[0].rows[1].pop();
        let e = write_report(tmp.path(), &r).unwrap_err();
        assert!(e.to_string().contains(REPORT_MD), "{e}");
        assert!(e.to_string().contains("row 2 has 1 cells"), "{e}");
        assert!(names(tmp.path()).is_empty());
    }

    #[test]
    fn markdown_alone_links_only_existing_figures() {
        let tmp = tempfile::tempdir().unwrap();
        let path = write_markdown(tmp.path(), "T", &[], &[], &[]).unwrap();
        let md = fs::read_to_string(path).unwrap();
        assert!(md.contains("No claims were checked."));
        assert!(!md.contains(".png"));

        write_chain_nmse(tmp.path(), &chains()).unwrap();
        let path = write_markdown(tmp.path(), "T", &[], &claims(), &[]).unwrap();
        let md = fs::read_to_string(path).unwrap();
        assert!(md.contains(&format!("]({CHAIN_NMSE_PNG})")));
        assert!(!md.contains(LATENT_XY_PNG));
        assert_eq!(md.matches("| yes |").count(), 1);
    }

    #[test]
    fn io_errors_name_the_path() {
        let tmp = tempfile::tempdir().unwrap();
        let blocker = tmp.path().join("file");
        fs::write(&blocker, b"x").unwrap();
        let e = write_report(&blocker.join("sub"), &report()).unwrap_err();
        assert!(matches!(e, ReportError::Io { .. }), "{e:?}");
        assert!(e.to_string().contains("create directory"), "{e}");
    }

    #[test]
    fn helpers() {
        assert!(wants_log_axis(0.01, 0.1));
        assert!(!wants_log_axis(0.01, 0.09));
        assert!(!wants_log_axis(0.0, 1.0));
        assert!(!wants_log_axis(-1.0, 100.0));
        assert_eq!(fmt_tick(0.25), "0.25");
        assert_eq!(fmt_tick(2.0), "2");
        assert_eq!(fmt_tick(1e-5), "1e-5");
        assert_eq!(fmt_tick(0.0), "0");
        assert_eq!(table_cell("a|b\nc"), "a\\|b<br>c");
        assert_eq!(table_cell(""), " ");
        assert_eq!(padded(1.0, 1.0, 0.1), 0.9..1.1);
        assert_eq!(padded(0.0, 0.0, 0.1), -1.0..1.0);
    }
}
