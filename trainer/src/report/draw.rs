//! The report's plotting kit: the embedded font, rendering to PNG, colours, axes, legends.

use std::ops::Range;
use std::path::Path;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use tactile_core::N_ELECTRODES;

use super::*;

// ---------------------------------------------------------------------------------------------
// Drawing

pub(crate) use tactile_plot::{Area, FONT};

/// Draw a `w`×`h` figure with `draw` and encode it as PNG (`tactile_plot::render`), its
/// errors naming `path`, the file it is for.
pub(crate) fn render(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&Area<'_>) -> Result<(), String>,
) -> Result<Vec<u8>, ReportError> {
    use tactile_plot::PlotError;
    let path = path.to_owned();
    tactile_plot::render(size, draw).map_err(|e| match e {
        PlotError::Font => ReportError::Font { path },
        PlotError::Draw(reason) => ReportError::Draw { path, reason },
        PlotError::Encode(source) => ReportError::Encode { path, source },
    })
}

pub(super) fn draw_err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Kelly's colours of maximum contrast (without white), one per electrode.
pub(super) const ELECTRODE_COLOURS: [RGBColor; N_ELECTRODES] = [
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

pub(super) use tactile_plot::series_colour;

/// `c` blended towards white by `t` (0: `c`, 1: white).
pub(super) fn lighten(c: RGBColor, t: f64) -> RGBColor {
    let l = |v: u8| (f64::from(v) + (255.0 - f64::from(v)) * t).round() as u8;
    RGBColor(l(c.0), l(c.1), l(c.2))
}

/// Padded axis range around `lo..hi`, never empty.
pub(super) fn padded(lo: f64, hi: f64, frac: f64) -> Range<f64> {
    let span = hi - lo;
    if span > 0.0 {
        (lo - span * frac)..(hi + span * frac)
    } else {
        let d = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        (lo - d)..(hi + d)
    }
}

/// Compact tick label: plain decimals in 1e-3..1e4, otherwise scientific.
pub(super) fn fmt_tick(v: f64) -> String {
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
pub(super) fn wants_log_axis(lo: f64, hi: f64) -> bool {
    lo > 0.0 && hi.is_finite() && hi / lo >= 10.0
}

/// Legend marker kinds.
#[derive(Clone, Copy)]
pub(super) enum Mark {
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
pub(super) fn draw_legend(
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
pub(super) fn fit_text(area: &Area<'_>, text: &str, style: &TextStyle<'_>, max_w: i32) -> String {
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
pub(super) fn skip_note(skipped: usize, what: &str) -> Option<String> {
    (skipped > 0).then(|| format!("{skipped} non-finite {what}\nleft out"))
}
