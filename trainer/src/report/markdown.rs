//! The report's markdown: the claims table, the figures with their captions, extra tables.

use std::path::{Path, PathBuf};

use super::*;

/// Write [`REPORT_MD`] into `dir` (created if missing) and return its path.
///
/// The report has `title` as its heading, `intro_lines` under it (markdown as given, each its
/// own paragraph), the claims table `| claim | paper | ours | verdict |` (`holds`, `does not
/// hold` or `not resolved`), the figures among [`LATENT_XY_PNG`], [`CHAIN_NMSE_PNG`] and [`ID_COSINE_PNG`] that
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
        md.push_str(&table_row(["claim", "paper", "ours", "verdict"]));
        md.push_str("| --- | --- | --- | --- |\n");
        for c in claims {
            let holds = match c.holds {
                Some(true) => "holds",
                Some(false) => "does not hold",
                None => "not resolved",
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
pub(super) const FIGURES: [(&str, &str, &str); 3] = [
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

pub(super) fn one_line(s: &str) -> String {
    s.split(['\r', '\n'])
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

pub(super) fn table_cell(s: &str) -> String {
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

pub(super) fn table_row<'a>(cells: impl IntoIterator<Item = &'a str>) -> String {
    let mut row = String::from("|");
    for c in cells {
        row.push(' ');
        row.push_str(&table_cell(c));
        row.push_str(" |");
    }
    row.push('\n');
    row
}

pub(super) fn check_tables(path: &Path, tables: &[Table]) -> Result<(), ReportError> {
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
