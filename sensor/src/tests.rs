use std::path::{Path, PathBuf};

use super::*;

fn shipped(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../sensors")
        .join(format!("{name}.toml"))
}

/// A copy of a shipped sensor in a temporary directory, with `edit` applied to its text and
/// `mesh` (if given) as its mesh.
fn variant(
    name: &str,
    edit: impl Fn(&str) -> String,
    mesh: Option<Vec<u8>>,
) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().expect("tempdir");
    let text = std::fs::read_to_string(shipped(name)).expect("shipped sensor");
    let stl = std::fs::read(shipped(name).with_extension("stl")).expect("shipped mesh");
    let path = dir.path().join(format!("{name}.toml"));
    std::fs::write(&path, edit(&text)).expect("write");
    std::fs::write(dir.path().join(format!("{name}.stl")), mesh.unwrap_or(stl)).expect("write");
    (dir, path)
}

#[test]
fn the_shipped_sensors_load_with_their_electrodes_under_the_skin() {
    for name in ["biotac", "dome", "pad"] {
        let s = Sensor::load(&shipped(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(s.name, name);
        assert_eq!(s.counts, [0, 4095]);
        assert!((s.thickness - 0.002).abs() < 1e-12);
        for e in &s.electrodes {
            let (_, d) = s.mesh.closest(&s.skin, &e.position).expect("skin faces");
            // The published BioTac positions lie 1.8 to 2.6 mm under its skin.
            assert!(
                d > 0.5 * s.thickness && d < 1.5 * s.thickness,
                "{name}: electrode {d} m deep"
            );
        }
        let surface = s.surface();
        let area: f64 = surface.iter().map(|(p, _)| p.area).sum();
        let expected = match name {
            // Cylinder 21 mm long and a hemisphere, radius 7.08 mm.
            "biotac" => 2.0 * std::f64::consts::PI * 7.08e-3 * (21e-3 + 7.08e-3),
            // A cap up to 85 degrees of radius 12 mm.
            "dome" => 2.0 * std::f64::consts::PI * 144e-6 * (1.0 - 85f64.to_radians().cos()),
            _ => 24e-3 * 18e-3,
        };
        assert!(
            (area / expected - 1.0).abs() < 0.01,
            "{name}: area {area} against {expected}"
        );
        // Points about POINT_SPACING apart: between 1 and 8 per spacing squared.
        let density = surface.len() as f64 * POINT_SPACING * POINT_SPACING / area;
        assert!(
            (1.0..8.0).contains(&density),
            "{name}: {density} points per spacing^2"
        );
        let on_nail = surface.iter().filter(|(_, n)| *n).count();
        assert_eq!(
            on_nail > 0,
            name == "biotac",
            "{name}: {on_nail} nail points"
        );
        for (p, nail) in surface.iter().filter(|(_, n)| *n) {
            assert!(s.mesh.normal(p.face as usize).z > 0.0 && *nail);
        }
        let entries: std::collections::BTreeMap<String, String> =
            s.header_entries().into_iter().collect();
        assert_eq!(entries[header::GEOMETRY], name);
        assert_eq!(entries[header::DESCRIPTION], s.text);
        assert_eq!(entries[header::FINGERPRINT].len(), 16);
    }
}

fn error_of(path: &Path) -> ConfigError {
    Sensor::load(path).expect_err("refused")
}

#[test]
fn a_missing_or_unknown_electrode_is_refused_at_its_line() {
    let (_d, p) = variant(
        "biotac",
        |t| {
            t.lines()
                .filter(|l| !l.starts_with("7 = "))
                .collect::<Vec<_>>()
                .join("\n")
        },
        None,
    );
    let e = error_of(&p);
    assert_eq!(e.key.as_deref(), Some("electrodes"));
    assert!(e.message.contains("electrode 7 is missing"), "{e}");
    assert!(e.line > 0, "{e}");

    let (_d, p) = variant("biotac", |t| t.replace("\n19 = ", "\n20 = "), None);
    let e = error_of(&p);
    assert_eq!(e.key.as_deref(), Some("electrodes.20"), "{e}");
    assert!(e.to_string().contains("biotac.toml:"), "{e}");
}

#[test]
fn non_finite_coordinates_and_bad_values_name_their_key() {
    let (_d, p) = variant(
        "dome",
        |t| {
            let at = t.find("position = [").expect("an electrode") + "position = [".len();
            let end = at + t[at..].find(',').expect("a comma");
            format!("{}inf{}", &t[..at], &t[end..])
        },
        None,
    );
    let e = error_of(&p);
    assert_eq!(e.key.as_deref(), Some("electrodes.1.position"), "{e}");
    assert!(e.line > 20, "{e}");
    let (_d, p) = variant("pad", |t| t.replace("format = 1", "format = 2"), None);
    assert_eq!(error_of(&p).key.as_deref(), Some("format"));
    let (_d, p) = variant("pad", |t| t.replace("max = 4095", "max = 0"), None);
    assert_eq!(error_of(&p).key.as_deref(), Some("counts.max"));
    let (_d, p) = variant(
        "pad",
        |t| t.replace("[counts]", "colour = \"red\"\n[counts]"),
        None,
    );
    let e = error_of(&p);
    assert!(e.message.contains("unknown field"), "{e}");
}

#[test]
fn a_mesh_with_a_hole_or_no_skin_is_refused() {
    let stl = std::fs::read(shipped("pad").with_extension("stl")).expect("mesh");
    // Binary STL: 80 bytes of header, a u32 count, 50 bytes per triangle: drop the last.
    let mut holed = stl[..stl.len() - 50].to_vec();
    let n = u32::from_le_bytes([holed[80], holed[81], holed[82], holed[83]]) - 1;
    holed[80..84].copy_from_slice(&n.to_le_bytes());
    let (_d, p) = variant("pad", |t| t.to_owned(), Some(holed));
    let e = error_of(&p);
    assert_eq!(e.key.as_deref(), Some("mesh"));
    assert!(e.message.contains("not closed"), "{e}");

    let (_d, p) = variant(
        "pad",
        |t| t.to_owned(),
        Some(b"solid x\nendsolid x\n".to_vec()),
    );
    let e = error_of(&p);
    assert_eq!(e.key.as_deref(), Some("mesh"), "{e}");

    let (_d, p) = variant(
        "pad",
        |t| t.replace("axis = [0.0, 0.0, -1.0]", "axis = [1.0, 1.0, 0.0]"),
        None,
    );
    let e = error_of(&p);
    assert_eq!(e.key.as_deref(), Some("skin"), "{e}");
    assert!(e.message.contains("no area"), "{e}");
}

#[test]
fn an_electrode_far_from_the_skin_is_refused() {
    let (_d, p) = variant(
        "biotac",
        |t| t.replace("7 = { position = [4.763,", "7 = { position = [47.63,"),
        None,
    );
    let e = error_of(&p);
    assert_eq!(e.key.as_deref(), Some("electrodes.7"), "{e}");
    assert!(
        e.message.contains("lies") && e.message.contains("mm from the skin"),
        "{e}"
    );
}

#[test]
fn a_recording_is_checked_against_the_sensor_it_names() {
    let biotac = Sensor::load(&shipped("biotac")).expect("biotac");
    let dome = Sensor::load(&shipped("dome")).expect("dome");
    let live: BTreeMap<String, String> = biotac.header_entries().into_iter().collect();
    assert_eq!(biotac.check_recording(&live, "live.mcap"), Ok(()));
    let e = dome
        .check_recording(&live, "live.mcap")
        .expect_err("another sensor");
    assert!(
        e.contains("is a recording of the sensor `biotac`, not of `dome`"),
        "{e}"
    );
    // The simulator's recordings carry no fingerprint: the electrodes decide.
    let mut sim = live.clone();
    sim.remove(header::FINGERPRINT);
    sim.remove(header::DESCRIPTION);
    assert_eq!(biotac.check_recording(&sim, "sim.mcap"), Ok(()));
    let mut moved = sim.clone();
    moved.insert(header::ELECTRODES.to_owned(), "[[0, 0, 0]]".to_owned());
    assert!(biotac.check_recording(&moved, "sim.mcap").is_err());
    // Another version of the file.
    let mut other = live;
    other.insert(
        header::FINGERPRINT.to_owned(),
        "0123456789abcdef".to_owned(),
    );
    let e = biotac
        .check_recording(&other, "old.mcap")
        .expect_err("changed file");
    assert!(e.contains("another version"), "{e}");
    let e = biotac
        .check_recording(&BTreeMap::new(), "bare.mcap")
        .expect_err("no sensor");
    assert!(e.contains("record --sensor"), "{e}");
}
