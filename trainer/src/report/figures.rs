//! The report's three figures: the latent map, the chained-prediction NMSE and the inverse
//! dynamics' cosine distances.

use std::ops::Range;
use std::path::Path;

use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use tactile_core::N_ELECTRODES;

use super::draw::*;
use super::*;

pub(super) const LEGEND_W: u32 = 240;

/// The chart type of the latent map and the cosine bars.
type XyChart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Points per electrode.
type PerElectrode = Vec<Vec<(f64, f64)>>;

/// The latent map's finite points per electrode, and how many were not finite.
fn latent_points(path: &Path, map: &LatentMap) -> Result<(PerElectrode, usize), ReportError> {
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
    let mut per: Vec<Vec<(f64, f64)>> = vec![Vec::new(); N_ELECTRODES];
    let mut skipped = 0;
    for p in &map.points {
        if p.x.is_finite() && p.y.is_finite() {
            per[usize::from(p.electrode)].push((p.x, p.y));
        } else {
            skipped += 1;
        }
    }
    if skipped == map.points.len() {
        return Err(ReportError::NoData {
            path: path.to_owned(),
            reason: format!("all {skipped} latent points are non-finite"),
        });
    }
    Ok((per, skipped))
}

/// Axis ranges around `points` with equal scales on both axes (the embedding approximates
/// geodesic distances): the shorter range widened to the plotting area's aspect ratio
/// (`pw`×`ph`, approximate, in pixels).
fn equal_scale_ranges(
    points: impl Iterator<Item = (f64, f64)>,
    (pw, ph): (f64, f64),
) -> (Range<f64>, Range<f64>) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in points {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    let (xr, yr) = (padded(x0, x1, 0.05), padded(y0, y1, 0.05));
    let (sx, sy) = (xr.end - xr.start, yr.end - yr.start);
    let scale = (sx / pw).max(sy / ph);
    let grow = |r: Range<f64>, want: f64| {
        let c = (r.start + r.end) / 2.0;
        (c - want / 2.0)..(c + want / 2.0)
    };
    (grow(xr, scale * pw), grow(yr, scale * ph))
}

/// Each electrode's cluster labelled at its mean, in black on a white halo.
fn label_clusters(chart: &mut XyChart<'_, '_>, per: &[Vec<(f64, f64)>]) -> Result<(), String> {
    let style = |col: &RGBColor| {
        (FONT, 18)
            .into_font()
            .color(col)
            .pos(Pos::new(HPos::Center, VPos::Center))
    };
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
    Ok(())
}

pub(super) fn render_latent_xy(path: &Path, map: &LatentMap) -> Result<Rendered, ReportError> {
    let (per, skipped) = latent_points(path, map)?;
    let (w, h) = (1100u32, 800u32);
    let area = (f64::from(w - LEGEND_W - 100), f64::from(h - 120));
    let (xr, yr) = equal_scale_ranges(per.iter().flatten().copied(), area);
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
        label_clusters(&mut chart, &per)?;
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
    Ok(Rendered::new(
        path,
        png,
        map.points.len() - skipped,
        skipped,
    ))
}

/// A chain curve split into runs of finite values, with its chain lengths as x.
pub(super) struct ChainLine {
    pub(super) label: String,
    pub(super) segments: Vec<Vec<(f64, f64)>>,
}

pub(super) fn render_chain_nmse(
    path: &Path,
    chains: &ChainCurves,
) -> Result<Rendered, ReportError> {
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
    Ok(Rendered::new(path, png, drawn, skipped))
}

pub(super) fn draw_chain_chart<Y>(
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

/// The methods of the cosine bars in order of first appearance, so each keeps its colour
/// across groups.
fn cosine_methods(bars: &CosineBars) -> Vec<String> {
    let mut methods: Vec<String> = Vec::new();
    for b in bars.groups.iter().flat_map(|g| &g.bars) {
        let m = one_line(&b.method);
        if !methods.contains(&m) {
            methods.push(m);
        }
    }
    methods
}

/// The cosine bars' y range, and how many values are drawn and skipped (non-finite).
fn cosine_range(path: &Path, bars: &CosineBars) -> Result<(Range<f64>, usize, usize), ReportError> {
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
    let span = if hi > lo { hi - lo } else { 1.0 };
    let top = if hi > 0.0 {
        hi + span * 0.12
    } else {
        span * 0.05
    };
    let bottom = if lo < 0.0 { lo - span * 0.12 } else { 0.0 };
    Ok((bottom..top, drawn, skipped))
}

/// One group's bars: per method a rotational (full colour) and a translational (light) bar,
/// each with its value above (or below) it.
fn draw_cosine_group(
    chart: &mut XyChart<'_, '_>,
    gi: usize,
    group: &CosineGroup,
    methods: &[String],
) -> Result<(), String> {
    let value_style = (FONT, 12)
        .into_font()
        .color(&BLACK)
        .pos(Pos::new(HPos::Center, VPos::Bottom));
    let slots = group.bars.len().max(1) as f64;
    let slot = 0.84 / slots;
    let bar_w = slot * 0.42;
    for (bi, b) in group.bars.iter().enumerate() {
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
    Ok(())
}

pub(super) fn render_id_cosine(path: &Path, bars: &CosineBars) -> Result<Rendered, ReportError> {
    let (yr, drawn, skipped) = cosine_range(path, bars)?;
    let methods = cosine_methods(bars);
    let n_groups = bars.groups.len();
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
        for (gi, g) in bars.groups.iter().enumerate() {
            draw_cosine_group(&mut chart, gi, g, &methods)?;
        }
        let mut entries = Vec::new();
        for (mi, m) in methods.iter().enumerate() {
            let colour = series_colour(mi);
            for (part, light) in [("rotational", false), ("translational", true)] {
                entries.push((format!("{m} {part}"), Mark::Bar { colour, light }));
            }
        }
        let note = skip_note(skipped, "values");
        draw_legend(&legend, "method, part", &entries, note.as_deref())
    })?;
    Ok(Rendered::new(path, png, drawn, skipped))
}
