//! The replay comparison's figure: both command traces, linear and angular, one above the other.
//! Drawn with plotters into an RGB buffer and encoded with `png`, as the trainer's report does
//! (the same embedded font, so nothing depends on system fonts).

use std::path::Path;

use plotters::prelude::*;
use plotters::style::FontStyle;

const FONT: &str = "sans-serif";
// The trainer's embedded DejaVu Sans (one copy of the font in the repository).
static FONT_BYTES: &[u8] = include_bytes!("../../trainer/assets/DejaVuSans.ttf");

const COLOURS: [RGBColor; 3] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
];

fn lighten(c: RGBColor) -> RGBColor {
    let l = |v: u8| v + ((255 - v) as f64 * 0.55) as u8;
    RGBColor(l(c.0), l(c.1), l(c.2))
}

/// Draw the recorded (dark) and replayed (light) twists of `rows` (time s, recorded, replayed)
/// to the PNG at `path`.
pub fn command_traces(path: &Path, rows: &[(f64, [f64; 6], [f64; 6])]) -> Result<(), String> {
    let err = |e: &dyn std::fmt::Display| format!("drawing {}: {e}", path.display());
    let _ = plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES);
    let (w, h) = (1100u32, 700u32);
    let mut rgb = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let (top, bottom) = root.split_vertically(h / 2);
        let t_end = rows.last().map_or(1.0, |r| r.0.max(1e-3));
        for (area, offset, scale, unit, name) in [
            (&top, 0usize, 1000.0, "mm/s", "linear"),
            (&bottom, 3usize, 1.0, "rad/s", "angular"),
        ] {
            let values = rows
                .iter()
                .flat_map(|(_, a, b)| (0..3).flat_map(move |i| [a[offset + i], b[offset + i]]))
                .map(|v| v * scale)
                .filter(|v| v.is_finite());
            let (lo, hi) = values.fold((0.0f64, 0.0f64), |(l, h), v| (l.min(v), h.max(v)));
            let pad = ((hi - lo) * 0.08).max(1e-6);
            let mut chart = ChartBuilder::on(area)
                .caption(
                    format!("{name} twist: recorded (dark) and replayed (light)"),
                    (FONT, 18),
                )
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(60)
                .build_cartesian_2d(0.0..t_end, (lo - pad)..(hi + pad))
                .map_err(|e| err(&e))?;
            chart
                .configure_mesh()
                .x_desc("time (s)")
                .y_desc(unit)
                .label_style((FONT, 13))
                .draw()
                .map_err(|e| err(&e))?;
            for (i, colour) in COLOURS.iter().enumerate() {
                let axis = ["x", "y", "z"][i];
                let recorded = rows.iter().map(|(t, a, _)| (*t, a[offset + i] * scale));
                chart
                    .draw_series(LineSeries::new(recorded, colour.stroke_width(2)))
                    .map_err(|e| err(&e))?
                    .label(format!("{axis} recorded"))
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], *colour));
                let light = lighten(*colour);
                let replayed = rows.iter().map(|(t, _, b)| (*t, b[offset + i] * scale));
                chart
                    .draw_series(LineSeries::new(replayed, light.stroke_width(2)))
                    .map_err(|e| err(&e))?
                    .label(format!("{axis} replayed"))
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], light));
            }
            chart
                .configure_series_labels()
                .label_font((FONT, 12))
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| err(&e))?;
        }
        root.present().map_err(|e| err(&e))?;
    }
    let mut bytes = Vec::new();
    let mut enc = png::Encoder::new(&mut bytes, w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().map_err(|e| err(&e))?;
    writer.write_image_data(&rgb).map_err(|e| err(&e))?;
    writer.finish().map_err(|e| err(&e))?;
    std::fs::write(path, bytes).map_err(|e| format!("{}: {e}", path.display()))
}
