//! The plotting kit shared by every figure the project draws (the trainer's report, the
//! simulator's evaluation plots): plotters on an in-memory RGB buffer with the embedded DejaVu
//! Sans font (no system font libraries; `assets/DejaVuSans-LICENSE.txt`), encoded as PNG by the
//! `png` crate, and the colours. One definition, so the two kinds of figure look alike.
// Functions stay under 80 lines or say why (`#[allow(clippy::too_many_lines, reason = ...)]`).
#![cfg_attr(not(test), warn(clippy::too_many_lines))]

use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;

/// The font family name the embedded font is registered under (plotters' sans-serif).
pub const FONT: &str = "sans-serif";
static FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// A figure's drawing area.
pub type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// Why a figure was not made.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The embedded font could not be parsed (a corrupt build).
    #[error("the embedded DejaVu Sans font could not be loaded")]
    Font,
    /// Drawing failed inside the plotting library.
    #[error("drawing failed: {0}")]
    Draw(String),
    /// PNG encoding failed.
    #[error("PNG encoding failed: {0}")]
    Encode(#[from] png::EncodingError),
}

fn register_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES).is_ok()
    });
    if ok { Ok(()) } else { Err(PlotError::Font) }
}

/// Draw a `w`×`h` figure on white with `draw` and encode it as PNG.
pub fn render(
    (w, h): (u32, u32),
    draw: impl FnOnce(&Area<'_>) -> Result<(), String>,
) -> Result<Vec<u8>, PlotError> {
    register_font()?;
    let mut rgb = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE)
            .map_err(|e| e.to_string())
            .and_then(|()| draw(&root))
            .and_then(|()| root.present().map_err(|e| e.to_string()))
            .map_err(PlotError::Draw)?;
    }
    let mut png_bytes = Vec::new();
    let mut enc = png::Encoder::new(&mut png_bytes, w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header()?;
    writer.write_image_data(&rgb)?;
    writer.finish()?;
    Ok(png_bytes)
}

/// A plotting library error as the message [`render`]'s `draw` returns.
pub fn draw_err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Tableau 10, for curves and methods (cycled past ten).
pub const SERIES_COLOURS: [RGBColor; 10] = [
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

/// The `i`th series colour ([`SERIES_COLOURS`], cycled).
pub fn series_colour(i: usize) -> RGBColor {
    SERIES_COLOURS[i % SERIES_COLOURS.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_figure_is_a_png_of_its_size() {
        let png = render((64, 48), |a| {
            a.draw(&Circle::new((32, 24), 10, series_colour(0).filled()))
                .map_err(draw_err)
        })
        .expect("rendered");
        assert_eq!(&png[1..4], b"PNG");
        let decoder = png::Decoder::new(std::io::Cursor::new(png));
        let info = decoder.read_info().expect("decodes").info().clone();
        assert_eq!((info.width, info.height), (64, 48));
    }
}
