//! The place map ([`tactile_trainer::place_map`]) on the simulator's BioTac demonstrations,
//! against the ground truth recorded in the same file: the demonstrations' places from the
//! arm's motion, and the map fitted with the shipped model's encoder, both ways.
//!
//! The recording is made as `tactile-sim demos` makes it, written to a file and prepared as
//! `tactile-train train` prepares one. Run with `-- --nocapture` for the figures.

use std::collections::HashMap;

use nalgebra::Vector3;
use tactile_config::{SimConfig, TrainerConfig};
use tactile_core::Reading;
use tactile_core::model::Model;
use tactile_hil_sim::skin::Skin;
use tactile_recording::{Record, Recording};

/// The `q`-quantile of `v` (sorted in place).
fn percentile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

#[test]
fn places_follow_the_truth_and_the_map_finds_them_again() {
    let cfg = SimConfig::default();
    let all: Vec<u32> = (0..49).collect();
    let bytes = tactile_hil_sim::cli::demos_recording(&cfg, &all, 0.3).expect("demos");
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("demos.mcap");
    std::fs::write(&path, &bytes).expect("write");
    let rec = Recording::from_bytes(&bytes).expect("read");
    let truth: HashMap<u64, tactile_ipc::GroundTruth> = rec
        .records
        .iter()
        .filter_map(|r| match r {
            Record::Truth(t) if t.in_contact == 1 => Some((t.sample_seq, *t)),
            _ => None,
        })
        .collect();
    let prep =
        tactile_trainer::pipeline::prepare(&path, &TrainerConfig::default(), None).expect("prep");
    let skin = Skin::from_config(&cfg).expect("skin");
    let error_mm = |i: usize, uv: [f64; 2]| -> Option<f64> {
        let t = truth.get(&prep.dataset.samples[i].seq)?;
        let p = skin.location(uv[0], uv[1]).ok()?.point;
        Some((p - Vector3::from(t.contact_point)).norm() * 1e3)
    };

    // The places from the arm's motion against the truth, and the estimates they start from.
    let (mut places, mut estimates) = (Vec::new(), Vec::new());
    assert!(
        prep.places.rigid * 10 >= prep.places.contacts * 9,
        "{} of {} contacts rigid",
        prep.places.rigid,
        prep.places.contacts
    );
    for ((i, e), place) in prep.contact_points.iter().zip(&prep.places.places) {
        let Some(t) = truth.get(&prep.dataset.samples[*i].seq) else {
            continue;
        };
        estimates.push((Vector3::from(*e) - Vector3::from(t.contact_point)).norm() * 1e3);
        if let Some(d) = place.and_then(|uv| error_mm(*i, uv)) {
            places.push(d);
        }
    }
    assert!(
        places.len() * 10 >= estimates.len() * 9,
        "most samples have a place"
    );
    let (p50, p90) = (percentile(&mut places, 0.5), percentile(&mut places, 0.9));
    let (e50, e90) = (
        percentile(&mut estimates, 0.5),
        percentile(&mut estimates, 0.9),
    );
    println!(
        "{} places against the truth: median {p50:.2} mm, 90th percentile {p90:.2} mm \
         (electrode estimates: {e50:.2}, {e90:.2})",
        places.len()
    );
    assert!(p50 < 1.0 && p90 < 2.0, "places: {p50} {p90}");
    assert!(
        p90 < e90,
        "the arm's motion improves on the estimates: {p90} vs {e90}"
    );

    // The map fitted with the shipped model's encoder finds each sample's place again from its
    // latent state and pressure (what `tactilectl status` shows), and maps that place and
    // pressure back to about the latent state.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let model = Model::from_safetensors(
        &std::fs::read(root.join("models/default.safetensors")).expect("model file"),
    )
    .expect("model");
    let map = tactile_trainer::place_map::fit(&model, &prep).expect("a map");
    map.validate().expect("valid");
    println!("{}", map.source);
    let mut found = Vec::new();
    for (i, _) in prep.contact_points.iter().step_by(5) {
        let s = &prep.dataset.samples[*i];
        let z = model.encode(&Reading::from_column_slice(&s.reading));
        let (uv, _) = map.place_of(&z, s.pressure).expect("a place");
        if let Some(d) = error_mm(*i, uv) {
            found.push(d);
        }
    }
    let (f50, f90) = (percentile(&mut found, 0.5), percentile(&mut found, 0.9));
    println!(
        "map: the place of a latent state against the truth: median {f50:.2} mm, 90th {f90:.2} mm"
    );
    assert!(f50 < 1.2 && f90 < 2.5, "place_of: {f50} {f90}");
    // Outside the demonstrated places: refused with the range.
    let e = map
        .latent_at(map.u[0] - 0.002, 0.0, None)
        .expect_err("beyond the grid");
    assert!(
        e.to_string().contains("outside the demonstrated places"),
        "{e}"
    );
}
