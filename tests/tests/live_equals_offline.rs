//! Live equals offline (issue 32): the same demonstrations recorded live (`tactile-train
//! record` beside `tactile-sim run --mode realtime --demo`, separate processes over shared
//! memory, the time stamps the machine's clock) and written by the simulator to a file
//! (`tactile-sim demos`) give the trainer the same data: the same samples, contact segments and
//! training tuples, tuple for tuple, with the same actions.

use std::collections::BTreeMap;
use std::path::Path;

use tactile_config::{DataSection, SimConfig};
use tactile_recording::{Record, Recording};
use tactile_tests::{Proc, workspace_root};
use tactile_trainer::preprocess::{Dataset, preprocess};

/// A rotation and a translation, short.
const DEMOS: [u32; 2] = [0, 21];
const SCALE: f64 = 0.2;

/// The demonstrations recorded live under a prefix of this test's own.
fn live(dir: &Path) -> Recording {
    let names = tactile_ipc::ServiceNames::unique("test-live-offline").expect("prefix");
    let prefix = names.prefix().to_owned();
    let out = dir.join("live.mcap");
    let sensor = workspace_root().join("sensors/biotac.toml");
    let mut recorder = tactile_tests::demonstrating::start_recorder(
        &prefix,
        &sensor,
        &out,
        &dir.join("record.log"),
    );
    let demos = DEMOS.map(|d| d.to_string()).join(",");
    let scale = SCALE.to_string();
    let mut sim = Proc::spawn(
        "tactile-sim",
        &[
            "--prefix", &prefix, "run", "--mode", "realtime", "--demo", &demos, "--scale", &scale,
        ],
    );
    tactile_tests::demonstrating::wait_demos_done(&prefix, 120);
    recorder.signal(libc::SIGINT);
    let (code, _) = recorder.stop();
    let log = std::fs::read_to_string(dir.join("record.log")).unwrap_or_default();
    assert_eq!(code, Some(0), "tactile-train record: {log}");
    sim.signal(libc::SIGTERM);
    let _ = sim.stop();
    let rec = Recording::read(&out).expect("read the live recording");
    assert!(rec.damage.is_none(), "{:?}", rec.damage);
    rec
}

/// The tuples of `d` by (step, sequence number of `t`): the three samples' sequence numbers and
/// the two actions.
/// A tuple's three sequence numbers and its two actions.
type TupleData = ([u64; 3], [f64; 6], [f64; 6]);

fn tuples(d: &Dataset) -> BTreeMap<(u32, u64), TupleData> {
    d.tuples
        .iter()
        .map(|t| {
            let seq = t.index.map(|i| d.samples[i].seq);
            ((t.step, seq[1]), (seq, t.a_prev, t.a_t))
        })
        .collect()
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn a_live_recording_gives_the_tuples_of_the_simulators_file() {
    let dir = tempfile::tempdir().expect("tmp");
    let live = live(dir.path());
    // The simulator's defaults, as the live `tactile-sim run` above has them.
    let offline_bytes =
        tactile_hil_sim::cli::demos_recording(&SimConfig::default(), &DEMOS, SCALE).expect("demos");
    let offline = Recording::from_bytes(&offline_bytes).expect("read the offline recording");

    let samples = |r: &Recording| -> Vec<tactile_ipc::TactileSample> {
        r.records
            .iter()
            .filter_map(|x| match x {
                Record::Tactile(s) => Some(*s),
                _ => None,
            })
            .collect()
    };
    let (on, off) = (samples(&live), samples(&offline));
    // Nothing missed at the start (the recorder said it records before the demonstrations
    // began), none dropped or repeated: the live file holds every sample of the file, the same
    // counts sequence number for sequence number, and then the rest the simulator served after
    // the demonstrations until the recorder stopped.
    assert_eq!(
        on.first().map(|s| s.seq),
        Some(0),
        "the live recording missed its start"
    );
    assert!(
        on.windows(2).all(|w| w[1].seq == w[0].seq + 1),
        "a sample was dropped or repeated"
    );
    assert!(
        on.len() >= off.len(),
        "{} live samples, {} in the file",
        on.len(),
        off.len()
    );
    for (a, b) in on.iter().zip(&off) {
        assert_eq!((a.seq, a.counts), (b.seq, b.counts), "sample {}", b.seq);
    }

    // Two short demonstrations: 1 s blocks and a 60 / 20 / 20 split, so that every split has
    // some.
    let cfg = DataSection {
        split_block_s: 1.0,
        split: [0.6, 0.2, 0.2],
        ..DataSection::default()
    };
    let (dl, df) = (
        preprocess(&live, &cfg).expect("preprocess live"),
        preprocess(&offline, &cfg).expect("preprocess offline"),
    );
    // The same contact segments, by sequence number.
    let segs = |d: &Dataset| -> Vec<(u64, u64)> {
        d.segments
            .iter()
            .map(|s| (d.samples[s.start].seq, d.samples[s.end - 1].seq))
            .collect()
    };
    assert_eq!(segs(&dl), segs(&df));
    // The same tuples, with the same actions (the robot states fall between the same samples
    // on the machine's clock as on the simulated one) and nearly the same tared, filtered
    // readings (the zero-phase filter runs backwards from each file's end, and the live one
    // ends later: measured 0.13 counts at most, at the end of the last contact, of readings of
    // hundreds).
    let (tl, tf) = (tuples(&dl), tuples(&df));
    assert_eq!(
        tl.keys().collect::<Vec<_>>(),
        tf.keys().collect::<Vec<_>>(),
        "{} live tuples, {} offline",
        tl.len(),
        tf.len()
    );
    let (mut worst_action, mut worst_reading) = (0.0_f64, 0.0_f64);
    for (key, (seq, a_prev, a_t)) in &tf {
        let (seq_l, a_prev_l, a_t_l) = &tl[key];
        assert_eq!(seq, seq_l);
        worst_action = worst_action
            .max(max_abs_diff(a_prev, a_prev_l))
            .max(max_abs_diff(a_t, a_t_l));
    }
    for (a, b) in dl.samples.iter().zip(&df.samples) {
        if b.segment.is_some() {
            worst_reading = worst_reading.max(max_abs_diff(&a.reading, &b.reading));
        }
    }
    println!(
        "{} tuples alike; largest difference: action {worst_action:e}, reading {worst_reading:e} \
         counts",
        tf.len()
    );
    assert!(worst_action < 1e-9, "actions differ by {worst_action}");
    assert!(
        worst_reading < 0.5,
        "readings differ by {worst_reading} counts"
    );

    // The skin trained on: with `--sensor`, the file's for both (the simulator's file carries
    // its built-in skin, an analytic surface; the live one the recorder's sensor file, a sampled
    // mesh), so the contact points estimated from the same readings are the same points.
    let sensor = tactile_sensor::Sensor::load(&workspace_root().join("sensors/biotac.toml"))
        .expect("the BioTac's sensor file");
    let offline_path = dir.path().join("offline.mcap");
    std::fs::write(&offline_path, &offline_bytes).expect("write the offline recording");
    let mut tcfg = tactile_config::TrainerConfig {
        data: cfg,
        ..Default::default()
    };
    tcfg.geodesic.bin_size = 100;
    let points = |path: &Path, sensor: Option<&tactile_sensor::Sensor>| {
        let p = tactile_trainer::pipeline::prepare(path, &tcfg, sensor).expect("prepare");
        p.contact_points
            .iter()
            .map(|(i, x)| (p.dataset.samples[*i].seq, nalgebra::Vector3::from(*x)))
            .collect::<BTreeMap<u64, _>>()
    };
    let (pl, pf) = (
        points(&dir.path().join("live.mcap"), Some(&sensor)),
        points(&offline_path, Some(&sensor)),
    );
    let own = points(&offline_path, None);
    assert_eq!(pl.keys().collect::<Vec<_>>(), pf.keys().collect::<Vec<_>>());
    let apart = |a: &BTreeMap<u64, nalgebra::Vector3<f64>>,
                 b: &BTreeMap<u64, nalgebra::Vector3<f64>>| {
        let d: Vec<f64> = a
            .iter()
            .filter_map(|(k, x)| b.get(k).map(|y| (x - y).norm()))
            .collect();
        (
            d.iter().sum::<f64>() / d.len().max(1) as f64,
            d.iter().copied().fold(0.0, f64::max),
        )
    };
    let (mean, max) = apart(&pl, &pf);
    let (own_mean, own_max) = apart(&own, &pf);
    println!(
        "{} contact points: live and offline on the sensor file's skin {:.4} mm apart on \
         average ({:.4} mm at most); the file's built-in skin against the sensor file's {:.4} mm \
         ({:.4} mm)",
        pf.len(),
        mean * 1e3,
        max * 1e3,
        own_mean * 1e3,
        own_max * 1e3
    );
    assert!(
        mean < 1e-5,
        "live and offline contact points {mean} m apart"
    );
}
