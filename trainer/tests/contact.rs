//! Contact points estimated from electrode values ([`tactile_trainer::contact`]) on the
//! simulator's demonstrations, against the ground truth recorded in the same file; and the
//! refusals of headers without a usable sensor geometry.
//!
//! The recording is made as `tactile-sim demos` makes it (the same header,
//! `tactile_hil_sim::cli::demos_header`, the same records), in memory, and read back: the
//! trainer sees only what a file gives it. Run with `-- --nocapture` for the figures.

use std::collections::HashMap;

use nalgebra::Vector3;
use tactile_config::{DataSection, SimConfig, SkinGeometry};
use tactile_core::N_ELECTRODES;
use tactile_hil_sim::world::World;
use tactile_recording::{Header, Record, Recording};
use tactile_trainer::contact::{ContactError, KEY_ELECTRODES, KEY_GEOMETRY, KEY_POINTS, SkinModel};
use tactile_trainer::preprocess::preprocess;

/// A recording of the demonstrations `indices` at `scale` on skin `geometry`, written and read
/// back as a file would be.
fn demos(geometry: SkinGeometry, indices: &[u32], scale: f64) -> (Recording, World) {
    let mut cfg = SimConfig::default();
    cfg.skin.geometry = geometry;
    let bytes = tactile_hil_sim::cli::demos_recording(&cfg, indices, scale).expect("demos");
    (
        Recording::from_bytes(&bytes).expect("read"),
        World::new(&cfg).expect("world"),
    )
}

fn stats(mut e: Vec<f64>) -> (f64, f64, f64) {
    e.sort_by(f64::total_cmp);
    let mean = e.iter().sum::<f64>() / e.len() as f64;
    (mean, e[e.len() / 2], e[e.len() - 1])
}

/// Projection onto the nearest point of the header's cloud instead of the exact surface: at most
/// half the diagonal of a 0.5 mm cell (0.35 mm), plus the header's 1 um rounding.
const PROJECTION_TOLERANCE: f64 = 0.0004;

#[test]
fn estimated_contact_points_follow_the_ground_truth() {
    // Mean-error bounds per skin. The simulator's own measurement of this estimator
    // (hil_sim/README.md, noise-free static presses over the demonstrated area) is a mean of
    // 1.17 mm on the BioTac (max 3.7 mm) and 0.72 / 0.71 mm on the dome / pad. Here the readings
    // are the trainer's: noisy, tared with offsets estimated from the recording, low-passed at
    // 1 Hz while the finger rolls or slides (the zero-phase filter blends about +-0.3 s of
    // motion), and the contact segments include the light edges of each touch; and the
    // projection is onto the nearest cloud point (<= 0.35 mm). The bounds allow that on top of
    // the static figure: 1.17 mm + 0.35 mm + 0.5 mm of filtering and edges ~= 2 mm on the BioTac,
    // and 1.5 mm on the others.
    for (geometry, indices, bound) in [
        (SkinGeometry::Biotac, &[0u32, 8, 15, 23, 31, 40][..], 0.002),
        (SkinGeometry::Dome, &[3, 26, 44][..], 0.0015),
        (SkinGeometry::Pad, &[5, 30, 47][..], 0.0015),
    ] {
        let (rec, world) = demos(geometry, indices, 0.2);
        let skin_bytes: usize = [KEY_GEOMETRY, KEY_ELECTRODES, KEY_POINTS]
            .iter()
            .map(|k| k.len() + rec.header.extra.get(*k).map_or(0, String::len))
            .sum();
        let model = SkinModel::from_header(&rec.header).expect("skin model");
        assert_eq!(model.geometry(), world.skin().name());
        assert_eq!(model.points().len(), world.skin().points().len());
        let cfg = DataSection {
            split: [0.34, 0.33, 0.33],
            ..DataSection::default()
        };
        let data = preprocess(&rec, &cfg).expect("preprocess");
        let truth: HashMap<u64, _> = rec
            .records
            .iter()
            .filter_map(|r| match r {
                Record::Truth(t) => Some((t.sample_seq, *t)),
                _ => None,
            })
            .collect();
        let estimates = model.estimate_all(&data.samples);
        assert_eq!(estimates.len(), data.samples.len());
        let (mut errors, mut off_truth, mut vs_sim) = (Vec::new(), 0, 0.0_f64);
        for (s, est) in data.samples.iter().zip(&estimates) {
            if s.segment.is_none() {
                continue;
            }
            let est = Vector3::from(est.expect("an in-contact sample has weights"));
            // The same estimator in the simulator, with its exact projection.
            let sim = world
                .skin()
                .estimate_contact(&s.reading)
                .expect("simulator estimate");
            vs_sim = vs_sim.max((est - sim).norm());
            let t = truth.get(&s.seq).expect("ground truth of every sample");
            if t.in_contact == 0 {
                // The filter holds the pressure up briefly after the release.
                off_truth += 1;
                continue;
            }
            errors.push((est - Vector3::from(t.contact_point)).norm());
        }
        let n = errors.len();
        let (mean, median, max) = stats(errors);
        println!(
            "{geometry:?}: {n} in-contact samples ({off_truth} more where the truth is off \
             contact), error mean {:.2} mm, median {:.2} mm, max {:.2} mm; vs the simulator's \
             exact projection max {:.3} mm; skin header {skin_bytes} bytes",
            mean * 1e3,
            median * 1e3,
            max * 1e3,
            vs_sim * 1e3
        );
        assert!(n > 200, "{geometry:?}: only {n} samples compared");
        assert!(
            vs_sim < PROJECTION_TOLERANCE,
            "{geometry:?}: {vs_sim} m from the simulator's estimate"
        );
        assert!(mean < bound, "{geometry:?}: mean error {mean} m >= {bound}");
        assert!(skin_bytes < 1_000_000, "{geometry:?}: {skin_bytes} bytes");
    }
}

fn header(entries: &[(&str, String)]) -> Header {
    Header {
        producer: "test".into(),
        extra: entries
            .iter()
            .map(|(k, v)| ((*k).to_owned(), v.clone()))
            .collect(),
        ..Header::default()
    }
}

fn electrodes(n: usize) -> String {
    let v: Vec<[f64; 3]> = (0..n).map(|i| [i as f64 * 1e-3, 0.0, -0.005]).collect();
    serde_json::to_string(&v).expect("json")
}

fn good() -> Vec<(&'static str, String)> {
    vec![
        (KEY_GEOMETRY, "pad".into()),
        (KEY_ELECTRODES, electrodes(N_ELECTRODES)),
        (KEY_POINTS, "[[0,0,-0.007],[0.018,0,-0.007]]".into()),
    ]
}

#[test]
fn the_estimate_is_the_projected_squared_weight_centroid() {
    let m = SkinModel::from_header(&header(&good())).expect("model");
    assert_eq!(m.geometry(), "pad");
    assert_eq!(m.points().len(), 2);
    // All weight on the last electrode (x = 18 mm): its nearest skin point.
    let mut t = [0.0; N_ELECTRODES];
    t[N_ELECTRODES - 1] = -50.0;
    let c = m.centroid(&t).expect("centroid");
    assert!(
        (Vector3::from(c) - Vector3::new(0.018, 0.0, -0.005)).norm() < 1e-15,
        "{c:?}"
    );
    assert_eq!(m.estimate(&t), Some([0.018, 0.0, -0.007]));
    // Squared weights: -30 and 30 counts on electrodes 0 and 2 (x = 0 and 2 mm) weigh alike;
    // 1 count on electrode 18 moves the centroid by 18 mm / 1801.
    let mut t = [0.0; N_ELECTRODES];
    t[0] = -30.0;
    t[2] = 30.0;
    t[18] = 1.0;
    let c = m.centroid(&t).expect("centroid");
    assert!(
        (c[0] - (0.002 * 900.0 + 0.018) / 1801.0).abs() < 1e-15,
        "{c:?}"
    );
    assert_eq!(m.estimate(&t), Some([0.0, 0.0, -0.007]));
    // No weight, or a value that is not finite: no estimate.
    assert_eq!(m.estimate(&[0.0; N_ELECTRODES]), None);
    let mut t = [1.0; N_ELECTRODES];
    t[3] = f64::NAN;
    assert_eq!(m.estimate(&t), None);
    t[3] = f64::INFINITY;
    assert_eq!(m.estimate(&t), None);
}

#[test]
fn a_missing_key_says_where_to_get_a_recording_with_the_geometry() {
    for key in [KEY_GEOMETRY, KEY_ELECTRODES, KEY_POINTS] {
        let mut e = good();
        e.retain(|(k, _)| *k != key);
        let err = SkinModel::from_header(&header(&e)).expect_err("missing key");
        assert_eq!(
            err,
            ContactError::MissingKey {
                key,
                producer: "test".into()
            }
        );
        let msg = err.to_string();
        assert!(
            msg.contains(key) && msg.contains("tactile-sim demos --out"),
            "{msg}"
        );
    }
    // A header of the default kind (what a live recording writes) has none of them.
    let err = SkinModel::from_header(&Header::default()).expect_err("no geometry");
    assert!(matches!(err, ContactError::MissingKey { .. }), "{err:?}");
}

#[test]
fn bad_json_names_the_key_and_the_parser_message() {
    for (key, value) in [
        (KEY_ELECTRODES, "[[0, 0, 0], oops]"),
        (KEY_ELECTRODES, ""),
        (KEY_POINTS, "[[0, 0]]"),
        (KEY_POINTS, "{}"),
        (KEY_POINTS, "[[0, 0, null]]"),
        (KEY_POINTS, "[[0, 0, 1e999]]"),
    ] {
        let mut e = good();
        for (k, v) in &mut e {
            if *k == key {
                *v = value.to_owned();
            }
        }
        let err = SkinModel::from_header(&header(&e)).expect_err("bad JSON");
        let ContactError::BadJson { key: k, message } = &err else {
            panic!("{value:?}: {err:?}");
        };
        assert_eq!(*k, key);
        assert!(message.contains("line 1"), "{value:?}: {message}");
        let msg = err.to_string();
        assert!(msg.contains(key) && msg.contains(message.as_str()), "{msg}");
    }
}

#[test]
fn wrong_electrode_counts_empty_and_non_finite_points_are_refused() {
    for n in [0, 18, 20] {
        let mut e = good();
        e[1].1 = electrodes(n);
        let err = SkinModel::from_header(&header(&e)).expect_err("count");
        assert_eq!(err, ContactError::ElectrodeCount { found: n });
        let msg = err.to_string();
        assert!(
            msg.contains(&format!("holds {n} electrode")) && msg.contains("19"),
            "{msg}"
        );
    }
    let mut e = good();
    e[2].1 = "[]".into();
    let err = SkinModel::from_header(&header(&e)).expect_err("empty");
    assert_eq!(err, ContactError::NoPoints);
    // JSON has no NaN or infinity; a model built from numbers directly is checked as well.
    let el = vec![[0.0; 3]; N_ELECTRODES];
    let err =
        SkinModel::new("pad".into(), &el, vec![[0.0; 3], [f64::NAN, 0.0, 0.0]]).expect_err("NaN");
    assert!(
        matches!(
            err,
            ContactError::NonFinite {
                key: KEY_POINTS,
                index: 1,
                ..
            }
        ),
        "{err:?}"
    );
    let mut el = el;
    el[4][2] = f64::INFINITY;
    let err = SkinModel::new("pad".into(), &el, vec![[0.0; 3]]).expect_err("inf");
    assert!(
        matches!(
            err,
            ContactError::NonFinite {
                key: KEY_ELECTRODES,
                index: 4,
                ..
            }
        ),
        "{err:?}"
    );
}
