//! `tactile-sim eval --plot DIR`: a figure per trial (the contact error and the latent error over
//! time, the contact point's path on the skin) and a summary of the whole evaluation (success by
//! motion type, each trial's error before and after, the time to settle), as PNG; each trial's
//! figure also shows the commanded speed, which holds at zero once the servo settled.
//!
//! The path on the skin is drawn as seen from outside along the target's contact normal: the
//! skin's surface points that face that way in grey, the start, the target and the path between
//! them, in millimetres of the finger frame.

use std::path::{Path, PathBuf};

use anyhow::Context;
use nalgebra::Vector3;
use plotters::prelude::*;
use tactile_plot::{Area, FONT, PlotError, draw_err, render, series_colour};

use super::score::{REST_LINEAR_SPEED, Trial, TrialTrace};
use crate::skin::Skin;

/// Where the figures go and what they are drawn against.
pub struct Plotter {
    dir: PathBuf,
    skin: Skin,
    tolerance_mm: f64,
    timeout_s: f64,
}

impl Plotter {
    /// Make `dir` (if missing) for the figures of an evaluation on `skin`, with success within
    /// `tolerance_mm` and trials of `timeout_s`.
    pub fn new(dir: &Path, skin: Skin, tolerance_mm: f64, timeout_s: f64) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("--plot {}: creating the directory", dir.display()))?;
        Ok(Self {
            dir: dir.to_owned(),
            skin,
            tolerance_mm,
            timeout_s,
        })
    }

    /// `trial-NNN.png` for `trial`; returns its path.
    pub fn trial(&self, trial: &Trial, trace: &TrialTrace) -> anyhow::Result<PathBuf> {
        let path = self.dir.join(format!("trial-{:03}.png", trial.index));
        let png = render((2000, 480), |root| {
            draw_trial(root, trial, trace, &self.skin, self.tolerance_mm)
        });
        write(&path, png)
    }

    /// The directory the figures go into.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// `summary.png` for `trials`; returns its path.
    pub fn summary(&self, trials: &[Trial]) -> anyhow::Result<PathBuf> {
        let path = self.dir.join("summary.png");
        let png = render((1500, 480), |root| {
            draw_summary(root, trials, self.tolerance_mm, self.timeout_s)
        });
        write(&path, png)
    }
}

fn write(path: &Path, png: Result<Vec<u8>, PlotError>) -> anyhow::Result<PathBuf> {
    let png = png.with_context(|| format!("drawing {}", path.display()))?;
    std::fs::write(path, png).with_context(|| format!("writing {}", path.display()))?;
    Ok(path.to_owned())
}

/// The range of the finite values of `v`, padded by 5 % (`lo..hi` when there is none), from 0
/// when `from_zero`.
fn range_of(v: impl Iterator<Item = f64>, from_zero: bool) -> std::ops::Range<f64> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for x in v.filter(|x| x.is_finite()) {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if !lo.is_finite() {
        return 0.0..1.0;
    }
    if from_zero {
        lo = lo.min(0.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    (lo - pad)..(hi + pad)
}

/// The chart's legend, the same on every panel.
fn legend<'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'a>, CT>,
) -> Result<(), String> {
    chart
        .configure_series_labels()
        .label_font((FONT, 14))
        .border_style(BLACK)
        .background_style(WHITE.mix(0.8))
        .draw()
        .map_err(draw_err)
}

/// A line over time, broken where the value is not finite.
fn time_series(
    area: &Area<'_>,
    caption: &str,
    y_desc: &str,
    t: &[f64],
    y: &[f64],
    level: Option<(f64, &str)>,
) -> Result<(), String> {
    let t_max = t.last().copied().unwrap_or(1.0).max(0.1);
    let y_range = range_of(y.iter().copied().chain(level.map(|l| l.0)), true);
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FONT, 20))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max, y_range)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("time since enabled (s)")
        .y_desc(y_desc)
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .draw()
        .map_err(draw_err)?;
    let mut run = Vec::new();
    for (&ti, &yi) in t.iter().zip(y) {
        if yi.is_finite() {
            run.push((ti, yi));
        } else if !run.is_empty() {
            chart
                .draw_series(LineSeries::new(std::mem::take(&mut run), series_colour(0)))
                .map_err(draw_err)?;
        }
    }
    chart
        .draw_series(LineSeries::new(run, series_colour(0).stroke_width(2)))
        .map_err(draw_err)?;
    if let Some((v, label)) = level {
        chart
            .draw_series(LineSeries::new(
                [(0.0, v), (t_max, v)],
                series_colour(1).stroke_width(1),
            ))
            .map_err(draw_err)?
            .label(label)
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], series_colour(1)));
        legend(&mut chart)?;
    }
    Ok(())
}

/// An orthonormal basis of the plane across `n` (the view along `n`).
fn view_axes(n: Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let n = if n.norm() > 0.0 {
        n.normalize()
    } else {
        Vector3::z()
    };
    let helper = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let a = n.cross(&helper).normalize();
    (a, n.cross(&a))
}

fn draw_skin_path(area: &Area<'_>, trace: &TrialTrace, skin: &Skin) -> Result<(), String> {
    let (goal, normal) = (Vector3::from(trace.goal.0), Vector3::from(trace.goal.1));
    let (a, b) = view_axes(normal);
    let view = |p: &Vector3<f64>| (1e3 * (p - goal).dot(&a), 1e3 * (p - goal).dot(&b));
    let path: Vec<(f64, f64)> = trace
        .contact
        .iter()
        .map(|p| view(&Vector3::from(*p)))
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    // The window: the path and the target with 4 mm around, square (equal scales).
    let half = path
        .iter()
        .map(|(x, y)| x.abs().max(y.abs()))
        .fold(0.0, f64::max)
        + 4.0;
    let mut chart = ChartBuilder::on(area)
        .caption("contact point on the skin (mm)", (FONT, 20))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(-half..half, -half..half)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("across the target's normal (mm)")
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .draw()
        .map_err(draw_err)?;
    let facing = skin
        .points()
        .iter()
        .filter(|p| p.normal.dot(&normal) > 0.2)
        .map(|p| view(&p.position))
        .filter(|(x, y)| x.abs() < half && y.abs() < half);
    chart
        .draw_series(facing.map(|c| Circle::new(c, 2, RGBColor(0xB4, 0xB4, 0xB4).filled())))
        .map_err(draw_err)?;
    chart
        .draw_series(LineSeries::new(
            path.iter().copied(),
            series_colour(0).stroke_width(2),
        ))
        .map_err(draw_err)?
        .label("path")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], series_colour(0)));
    if let Some(&start) = path.first() {
        chart
            .draw_series([Circle::new(start, 6, series_colour(2).filled())])
            .map_err(draw_err)?
            .label("start")
            .legend(|(x, y)| Circle::new((x + 10, y), 5, series_colour(2).filled()));
    }
    chart
        .draw_series([Cross::new((0.0, 0.0), 8, series_colour(1).stroke_width(3))])
        .map_err(draw_err)?
        .label("target")
        .legend(|(x, y)| Cross::new((x + 10, y), 5, series_colour(1).stroke_width(2)));
    legend(&mut chart)
}

fn draw_trial(
    root: &Area<'_>,
    trial: &Trial,
    trace: &TrialTrace,
    skin: &Skin,
    tolerance_mm: f64,
) -> Result<(), String> {
    let title = format!(
        "trial {} ({}, {:.1} N): {:.2} mm -> {:.2} mm, {}",
        trial.index,
        trial.motion,
        trial.force_n,
        trial.start_error_mm,
        trial.final_error_mm,
        match (trial.converged_s, trial.holding.settled_s) {
            (Some(r), Some(s)) if trial.success => {
                format!("reached in {r:.1} s, settled in {s:.1} s")
            }
            _ if trial.reached => format!(
                "failed: reached, not still ({:.2} mm in the last seconds)",
                trial.holding.travel_mm
            ),
            _ => "failed".to_owned(),
        }
    );
    let root = root.titled(&title, (FONT, 22)).map_err(draw_err)?;
    let panels = root.split_evenly((1, 4));
    time_series(
        &panels[0],
        "contact error",
        "mm",
        &trace.t_s,
        &trace.contact_error_mm,
        Some((tolerance_mm, "tolerance")),
    )?;
    time_series(
        &panels[1],
        "latent error |z* - z|",
        "latent units",
        &trace.t_s,
        &trace.latent_error,
        None,
    )?;
    let (t, speed): (Vec<f64>, Vec<f64>) = trace.command.iter().map(|c| (c.0, c.1 * 1e3)).unzip();
    time_series(
        &panels[2],
        "commanded linear speed",
        "mm/s",
        &t,
        &speed,
        Some((REST_LINEAR_SPEED * 1e3, "at rest under")),
    )?;
    draw_skin_path(&panels[3], trace, skin)
}

/// The motion types in the trials, in first-seen order.
fn motions(trials: &[Trial]) -> Vec<&'static str> {
    let mut out: Vec<&'static str> = Vec::new();
    for t in trials {
        if !out.contains(&t.motion) {
            out.push(t.motion);
        }
    }
    out
}

fn draw_success(area: &Area<'_>, trials: &[Trial]) -> Result<(), String> {
    let kinds = motions(trials);
    let mut chart = ChartBuilder::on(area)
        .caption("success by motion", (FONT, 20))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..kinds.len().max(1) as f64, 0.0..112.0)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(0)
        .y_desc("trials reaching and holding the target (%)")
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .draw()
        .map_err(draw_err)?;
    for (i, kind) in kinds.iter().enumerate() {
        let of: Vec<&Trial> = trials.iter().filter(|t| t.motion == *kind).collect();
        let ok = of.iter().filter(|t| t.success).count();
        let pct = 100.0 * ok as f64 / of.len().max(1) as f64;
        let x = i as f64;
        chart
            .draw_series([Rectangle::new(
                [(x + 0.2, 0.0), (x + 0.8, pct)],
                series_colour(i).filled(),
            )])
            .map_err(draw_err)?;
        chart
            .draw_series([Text::new(
                format!("{kind}: {ok}/{}", of.len()),
                (x + 0.22, pct + 8.0),
                (FONT, 15),
            )])
            .map_err(draw_err)?;
    }
    Ok(())
}

fn draw_errors(area: &Area<'_>, trials: &[Trial], tolerance_mm: f64) -> Result<(), String> {
    let kinds = motions(trials);
    let all = trials
        .iter()
        .flat_map(|t| [t.start_error_mm, t.final_error_mm])
        .chain([tolerance_mm]);
    let r = range_of(all, true);
    let mut chart = ChartBuilder::on(area)
        .caption("contact error before and after", (FONT, 20))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(r.clone(), r.clone())
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("when enabled (mm)")
        .y_desc("at the timeout (mm)")
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .draw()
        .map_err(draw_err)?;
    chart
        .draw_series(LineSeries::new(
            [(r.start, tolerance_mm), (r.end, tolerance_mm)],
            BLACK.mix(0.5),
        ))
        .map_err(draw_err)?
        .label(format!("tolerance {tolerance_mm} mm"))
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.mix(0.5)));
    for (i, kind) in kinds.iter().enumerate() {
        let c = series_colour(i);
        let points = trials
            .iter()
            .filter(|t| t.motion == *kind && t.final_error_mm.is_finite())
            .map(|t| Circle::new((t.start_error_mm, t.final_error_mm), 4, c.filled()));
        chart
            .draw_series(points)
            .map_err(draw_err)?
            .label(*kind)
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, c.filled()));
    }
    legend(&mut chart)
}

fn draw_settled(area: &Area<'_>, trials: &[Trial], timeout_s: f64) -> Result<(), String> {
    let kinds = motions(trials);
    let t_max = timeout_s.max(0.1);
    let bins = 20usize;
    let width = t_max / bins as f64;
    let mut counts = vec![vec![0u32; bins]; kinds.len()];
    for t in trials.iter().filter(|t| t.success) {
        if let (Some(s), Some(k)) = (
            t.holding.settled_s,
            kinds.iter().position(|k| *k == t.motion),
        ) {
            counts[k][((s / width) as usize).min(bins - 1)] += 1;
        }
    }
    let top = (0..bins)
        .map(|b| counts.iter().map(|c| c[b]).sum::<u32>())
        .max()
        .unwrap_or(1)
        .max(1);
    let mut chart = ChartBuilder::on(area)
        .caption("time to settle (successes)", (FONT, 20))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..t_max, 0.0..f64::from(top) * 1.1)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("s")
        .y_desc("trials")
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .draw()
        .map_err(draw_err)?;
    // Stacked: each motion on top of the ones before it.
    let mut base = vec![0u32; bins];
    for (k, kind) in kinds.iter().enumerate() {
        let c = series_colour(k);
        let bars: Vec<Rectangle<(f64, f64)>> = (0..bins)
            .filter(|&b| counts[k][b] > 0)
            .map(|b| {
                let x = b as f64 * width;
                let (y0, y1) = (base[b], base[b] + counts[k][b]);
                Rectangle::new(
                    [(x, f64::from(y0)), (x + width * 0.9, f64::from(y1))],
                    c.filled(),
                )
            })
            .collect();
        for b in 0..bins {
            base[b] += counts[k][b];
        }
        chart
            .draw_series(bars)
            .map_err(draw_err)?
            .label(*kind)
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], c.filled()));
    }
    legend(&mut chart)
}

fn draw_summary(
    root: &Area<'_>,
    trials: &[Trial],
    tolerance_mm: f64,
    timeout_s: f64,
) -> Result<(), String> {
    let ok = trials.iter().filter(|t| t.success).count();
    let reached = trials.iter().filter(|t| t.reached).count();
    let title = format!(
        "{ok} of {} trials reached the target within {tolerance_mm} mm and held still there \
         ({reached} reached)",
        trials.len()
    );
    let root = root.titled(&title, (FONT, 22)).map_err(draw_err)?;
    let panels = root.split_evenly((1, 3));
    draw_success(&panels[0], trials)?;
    draw_errors(&panels[1], trials, tolerance_mm)?;
    draw_settled(&panels[2], trials, timeout_s)
}
