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
use std::path::{Path, PathBuf};

#[macro_use]
mod draw;
mod figures;
mod markdown;

pub(crate) use draw::{Area, FONT, render};
use figures::*;
pub use markdown::write_markdown;
use markdown::*;

/// File name of the latent x-y scatter in the report directory.
pub const LATENT_XY_PNG: &str = "latent_xy.png";
/// File name of the chained-prediction NMSE figure in the report directory.
pub const CHAIN_NMSE_PNG: &str = "chain_nmse.png";
/// File name of the inverse dynamics cosine distance figure in the report directory.
pub const ID_COSINE_PNG: &str = "id_cosine.png";
/// File name of the markdown report in the report directory.
pub const REPORT_MD: &str = "report.md";

/// One tactile sample's place in the latent space.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatentPoint {
    /// First latent coordinate.
    pub x: f64,
    /// Second latent coordinate.
    pub y: f64,
    /// Index (0-based, below [`tactile_core::N_ELECTRODES`]) of the electrode of maximum activation; the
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
    /// Whether ours bears the claim out (`holds`, `does not hold`); `None` where that cannot be
    /// decided (`not resolved`).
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
    write_report_with(dir, r, false)
}

/// [`write_report`], but a figure with nothing to draw is left out (an older file of its name
/// removed) and said so under the title, instead of failing: for a report some of whose models
/// may be missing (the report over seeds, where a training can diverge).
pub fn write_report_leaving_out_empty(dir: &Path, r: &Report) -> Result<Vec<PathBuf>, ReportError> {
    write_report_with(dir, r, true)
}

fn write_report_with(dir: &Path, r: &Report, leave_out: bool) -> Result<Vec<PathBuf>, ReportError> {
    let mut intro = r.intro.clone();
    let mut keep =
        |rendered: Result<Rendered, ReportError>| -> Result<Option<Rendered>, ReportError> {
            match rendered {
                Err(ReportError::NoData { path, reason }) if leave_out => {
                    intro.push(format!(
                        "{}: not drawn, nothing to plot ({reason}).",
                        file_name(&path)
                    ));
                    match fs::remove_file(&path) {
                        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                            Err(ReportError::Io {
                                path,
                                op: "remove the older figure",
                                source: e,
                            })
                        }
                        _ => Ok(None),
                    }
                }
                other => other.map(Some),
            }
        };
    let latent = keep(render_latent_xy(&dir.join(LATENT_XY_PNG), &r.latent))?;
    let chains = keep(render_chain_nmse(&dir.join(CHAIN_NMSE_PNG), &r.chains))?;
    let cosine = keep(render_id_cosine(&dir.join(ID_COSINE_PNG), &r.cosine))?;
    check_tables(&dir.join(REPORT_MD), &r.tables)?;
    create_dir(dir)?;
    let mut written = Vec::with_capacity(4);
    for (rendered, what) in [
        (latent, "latent points"),
        (chains, "NMSE values"),
        (cosine, "cosine distances"),
    ] {
        let Some(rendered) = rendered else {
            continue;
        };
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

// ---------------------------------------------------------------------------------------------
// Files

pub(super) fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

pub(super) fn create_dir(dir: &Path) -> Result<(), ReportError> {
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
pub(super) struct Rendered {
    pub(super) path: PathBuf,
    pub(super) png: Vec<u8>,
    pub(super) drawn: usize,
    pub(super) skipped: usize,
}

impl Rendered {
    pub(super) fn new(path: &Path, png: Vec<u8>, drawn: usize, skipped: usize) -> Self {
        Self {
            path: path.to_owned(),
            png,
            drawn,
            skipped,
        }
    }

    fn write(self) -> Result<Figure, ReportError> {
        write_atomic(&self.path, &self.png)?;
        Ok(Figure {
            path: self.path,
            drawn: self.drawn,
            skipped: self.skipped,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::draw::*;
    use super::*;
    use tactile_core::N_ELECTRODES;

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
        assert!(md.contains("| claim | paper | ours | verdict |\n| --- | --- | --- | --- |\n"));
        assert!(md.contains(
            "| AE reconstruction NMSE, every split | < 0.25 | 0.11 / 0.13 / 0.12 | holds |"
        ));
        assert!(
            md.contains("| MDS x-y distance vs geodesic NMSE | < 0.02 | 0.031 | does not hold |")
        );
        assert!(md.contains(
            "| NJ is the best ID model \\| pipe | qualitative | see figure | not resolved |"
        ));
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
        assert_eq!(md.matches("| holds |").count(), 1);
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
