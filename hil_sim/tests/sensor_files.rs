//! The sensor description files in `sensors/` are what `tactile-sim sensor-files` writes from the
//! simulator's built-in skins, and describe the same shapes.

use std::path::Path;

use tactile_config::SkinGeometry;
use tactile_hil_sim::sensor_files;
use tactile_hil_sim::skin::{Skin, geometry_name};
use tactile_sensor::Sensor;

#[test]
fn the_shipped_sensor_files_are_the_simulators_skins() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../sensors");
    for g in [SkinGeometry::Biotac, SkinGeometry::Dome, SkinGeometry::Pad] {
        let name = geometry_name(g);
        let (toml, stl) = sensor_files::files(g).expect("tessellation");
        let shipped = std::fs::read_to_string(dir.join(format!("{name}.toml"))).expect("toml");
        assert_eq!(
            shipped, toml,
            "sensors/{name}.toml differs from what `tactile-sim sensor-files --out sensors` writes"
        );
        let shipped = std::fs::read(dir.join(format!("{name}.stl"))).expect("stl");
        assert!(
            shipped == stl,
            "sensors/{name}.stl differs from `tactile-sim sensor-files`"
        );

        let sensor = Sensor::load(&dir.join(format!("{name}.toml"))).expect("loads");
        let skin = Skin::new(g);
        for (e, s) in sensor.electrodes.iter().zip(skin.sites()) {
            assert!(
                (e.position - s.position).norm() < 1e-6,
                "{name}: electrode moved"
            );
            assert!(
                (e.normal - s.normal).norm() < 1e-5,
                "{name}: electrode normal"
            );
        }
        // Every sampled point on the analytic surface (the tessellation's chord error) with the
        // analytic normal, and on the nail exactly where the simulator's skin has its nail.
        for (p, nail) in sensor.surface() {
            let (q, n) = skin.project(&p.position);
            assert!(
                (q - p.position).norm() < 5e-5,
                "{name}: point {:?} is {} m off the skin",
                p.position,
                (q - p.position).norm()
            );
            assert!(
                p.normal.dot(&n) > 0.99,
                "{name}: normal {:?} vs {n:?}",
                p.normal
            );
            if (p.position.z).abs() > 1e-3 {
                assert_eq!(nail, p.position.z > 0.0 && name == "biotac", "{name}: nail");
            }
        }
    }
}

#[test]
fn the_files_skin_coordinates_are_the_simulators() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../sensors");
    for g in [SkinGeometry::Biotac, SkinGeometry::Dome, SkinGeometry::Pad] {
        let name = geometry_name(g);
        let sensor = Sensor::load(&dir.join(format!("{name}.toml"))).expect("loads");
        let skin = Skin::new(g);
        let ([u0, u1], [v0, v1]) = skin.location_range();
        assert!(
            (sensor.coordinates.u[0] - u0).abs() < 1e-6,
            "{name}: u range"
        );
        assert!(
            (sensor.coordinates.v[1] - v1).abs() < 1e-5,
            "{name}: v range"
        );
        let mut worst = 0.0_f64;
        for i in 0..=10 {
            for j in 0..=10 {
                let u = u0 + (u1 - u0) * f64::from(i) / 10.0;
                let v = v0 + (v1 - v0) * f64::from(j) / 10.0;
                let Ok(truth) = skin.location(u, v) else {
                    // The dome's rim: off the file's skin as well.
                    assert!(
                        sensor.place(u, v).is_err(),
                        "{name}: ({u}, {v}) off the skin"
                    );
                    continue;
                };
                let p = sensor
                    .place(u, v)
                    .unwrap_or_else(|e| panic!("{name}: ({u}, {v}): {e}"));
                let d = (p.point - truth.point).norm();
                worst = worst.max(d);
                assert!(
                    d < 1e-4,
                    "{name}: ({u}, {v}) {:?} vs {:?}",
                    p.point,
                    truth.point
                );
                assert!(
                    p.normal.dot(&truth.normal) > 0.999,
                    "{name}: normal at ({u}, {v})"
                );
                assert!((p.yaw - truth.yaw).abs() < 1e-12);
                let (cu, cv) = sensor.coordinates_of(&truth.point).expect("coordinates");
                assert!((cu - u).abs() < 1e-4, "{name}: u of ({u}, {v}) is {cu}");
                if let Some(cv) = cv
                    && truth.point.y.hypot(truth.point.z) > 1e-3
                {
                    let dv = (cv - v + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
                        - std::f64::consts::PI;
                    assert!(dv.abs() < 1e-3, "{name}: v of ({u}, {v}) is {cv}");
                }
            }
        }
        println!(
            "{name}: places within {:.1} um of the simulator's",
            worst * 1e6
        );
        assert!(sensor.place(u1 + 0.001, 0.0).is_err());
    }
}

#[test]
fn a_shape_that_exists_only_as_a_file_is_demonstrated_on() {
    // sensors/ellipsoid.toml: no code of the project knows this shape.
    let mut cfg = tactile_config::SimConfig::default();
    cfg.skin.sensor = Some(Path::new(env!("CARGO_MANIFEST_DIR")).join("../sensors/ellipsoid.toml"));
    let bytes = tactile_hil_sim::cli::demos_recording(&cfg, &[0, 30], 0.2).expect("demos");
    let rec = tactile_recording::Recording::from_bytes(&bytes).expect("reads back");
    assert_eq!(rec.header.extra["skin.geometry"], "ellipsoid");
    assert!(rec.header.extra.contains_key("sensor.fingerprint"));
    let in_contact = rec
        .records
        .iter()
        .filter(|r| matches!(r, tactile_recording::Record::Truth(t) if t.in_contact == 1))
        .count();
    assert!(in_contact > 200, "{in_contact} samples in contact");
    // A file without [demonstrations] is refused with what to add.
    let dir = tempfile::tempdir().expect("tmp");
    let text = std::fs::read_to_string(cfg.skin.sensor.as_ref().expect("set")).expect("toml");
    let cut = text.find("[demonstrations]").expect("section");
    let end = cut + text[cut..].find("\n\n").expect("blank line");
    std::fs::write(
        dir.path().join("e.toml"),
        format!("{}{}", &text[..cut], &text[end..]),
    )
    .expect("write");
    std::fs::copy(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../sensors/ellipsoid.stl"),
        dir.path().join("ellipsoid.stl"),
    )
    .expect("mesh");
    cfg.skin.sensor = Some(dir.path().join("e.toml"));
    let e = tactile_hil_sim::world::World::new(&cfg).expect_err("no demonstrations");
    assert!(e.to_string().contains("[demonstrations]"), "{e}");
}
