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
