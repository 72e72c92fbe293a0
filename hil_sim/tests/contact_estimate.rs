//! The contact location a BioTac user estimates from electrode values (weighted centroid of the
//! sites, weights = squared tared values, projected on the skin) against the simulator's ground
//! truth. The figures printed here are the ones `hil_sim/README.md` quotes; run with
//! `cargo test -p tactile-hil-sim --test contact_estimate -- --nocapture`.

use nalgebra::Vector3;
use tactile_config::{SimConfig, SkinGeometry};
use tactile_hil_sim::world::World;

fn errors(g: SkinGeometry, force: f64) -> Vec<f64> {
    let mut cfg = SimConfig::default();
    cfg.skin.geometry = g;
    let mut w = World::new(&cfg).expect("world");
    let (us, vs): (Vec<f64>, Vec<f64>) = match g {
        // The pad area the demonstrations cover (pad: v is a yaw, the location is u alone).
        SkinGeometry::Biotac => (
            (0..12).map(|i| -0.016 + 0.002 * i as f64).collect(),
            (0..9).map(|j| -1.2 + 0.3 * j as f64).collect(),
        ),
        SkinGeometry::Dome => (
            (0..9).map(|i| -0.008 + 0.002 * i as f64).collect(),
            (0..7).map(|j| -0.9 + 0.3 * j as f64).collect(),
        ),
        SkinGeometry::Pad => (
            (0..9).map(|i| -0.008 + 0.002 * i as f64).collect(),
            vec![-0.5, 0.0, 0.5],
        ),
    };
    let mut out = Vec::new();
    for &u in &us {
        for &v in &vs {
            w.place_contact(u, v, force).expect("place");
            let (_, truth) = w.sample(0);
            let tared = w.clean_tared();
            let est = w.skin().estimate_contact(&tared).expect("in contact");
            out.push((est - Vector3::from(truth.contact_point)).norm());
        }
    }
    out
}

fn stats(mut e: Vec<f64>) -> (f64, f64, f64) {
    e.sort_by(f64::total_cmp);
    let mean = e.iter().sum::<f64>() / e.len() as f64;
    (mean, e[e.len() / 2], e[e.len() - 1])
}

#[test]
fn the_weighted_centroid_estimate_has_a_bounded_error() {
    for (g, bound_mean) in [
        (SkinGeometry::Biotac, 0.002),
        (SkinGeometry::Dome, 0.0015),
        (SkinGeometry::Pad, 0.0015),
    ] {
        for force in [1.0, 3.0] {
            let (mean, median, max) = stats(errors(g, force));
            println!(
                "{g:?} at {force} N: error mean {:.2} mm, median {:.2} mm, max {:.2} mm",
                mean * 1e3,
                median * 1e3,
                max * 1e3
            );
            assert!(mean < bound_mean, "{g:?}: mean error {mean}");
        }
    }
}
