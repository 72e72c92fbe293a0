//! The figure of a replay under another model (`tactiled --replay FILE --model M --out DIR`
//! writes `DIR/compare.csv`): both command traces, linear above angular, recorded dark and
//! replayed light. Drawn here rather than in the daemon, which links no plotting crate.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use crate::report::{FONT, ReportError, render, write_atomic};

/// One row of `compare.csv`: time (s), the recorded twist, the replayed twist.
pub type Row = (f64, [f64; 6], [f64; 6]);

/// The columns `compare.csv` starts with.
const HEADER: [&str; 13] = [
    "t_s", "rec_vx", "rec_vy", "rec_vz", "rec_wx", "rec_wy", "rec_wz", "new_vx", "new_vy",
    "new_vz", "new_wx", "new_wy", "new_wz",
];

/// The rows of a `compare.csv`, or what is wrong with it (naming the line).
pub fn read_csv(path: &Path, text: &str) -> Result<Vec<Row>, ReportError> {
    let bad = |line: usize, reason: String| ReportError::InvalidData {
        path: path.to_owned(),
        reason: format!("line {line}: {reason}"),
    };
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    if head.len() < HEADER.len() || head[..HEADER.len()] != HEADER {
        return Err(bad(
            1,
            format!(
                "not a replay comparison (tactiled --replay --out writes one); expected the columns {}",
                HEADER.join(",")
            ),
        ));
    }
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let v: Vec<f64> = line
            .split(',')
            .take(HEADER.len())
            .map(|c| c.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| bad(i + 2, format!("{e}")))?;
        if v.len() < HEADER.len() {
            return Err(bad(
                i + 2,
                format!("{} columns, not {}", v.len(), HEADER.len()),
            ));
        }
        let twist = |at: usize| std::array::from_fn(|k| v[at + k]);
        rows.push((v[0], twist(1), twist(7)));
    }
    Ok(rows)
}

/// Draw `rows` to the PNG at `path` (written atomically).
pub fn write(path: &Path, rows: &[Row]) -> Result<PathBuf, ReportError> {
    if rows.is_empty() {
        return Err(ReportError::NoData {
            path: path.to_owned(),
            reason: "the comparison has no cycles".into(),
        });
    }
    let png = render(path, (1100, 700), |root| draw(root, rows))?;
    write_atomic(path, &png)?;
    Ok(path.to_owned())
}

const COLOURS: [RGBColor; 3] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
];

fn lighten(c: RGBColor) -> RGBColor {
    let l = |v: u8| v + ((255 - v) as f64 * 0.55) as u8;
    RGBColor(l(c.0), l(c.1), l(c.2))
}

fn draw(root: &crate::report::Area<'_>, rows: &[Row]) -> Result<(), String> {
    let err = |e: &dyn std::fmt::Display| e.to_string();
    let (top, bottom) = root.split_vertically(350);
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
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_comparison_csv_is_drawn_and_a_foreign_csv_is_refused_naming_the_line() {
        let dir = tempfile::tempdir().expect("tmp");
        let mut text = format!("{},diff_linear,diff_angular\n", HEADER.join(","));
        for k in 0..50 {
            let t = f64::from(k) * 0.01;
            text.push_str(&format!(
                "{t},0.001,0,0,0,0,0.1,0.0011,0,0,0,0,{},0.0001,0.01\n",
                0.1 + t
            ));
        }
        let csv = dir.path().join("compare.csv");
        let rows = read_csv(&csv, &text).expect("rows");
        assert_eq!(rows.len(), 50);
        assert_eq!(rows[3].2[0], 0.0011);
        let png = write(&dir.path().join("compare.png"), &rows).expect("png");
        let bytes = std::fs::read(png).expect("read");
        assert_eq!(&bytes[1..4], b"PNG");

        let err = read_csv(&csv, "a,b\n1,2\n").expect_err("foreign");
        assert!(err.to_string().contains("line 1"), "{err}");
        let broken = text.replacen("0.001,0,0", "0.001,x,0", 1);
        let err = read_csv(&csv, &broken).expect_err("broken");
        assert!(err.to_string().contains("line 2"), "{err}");
    }
}
