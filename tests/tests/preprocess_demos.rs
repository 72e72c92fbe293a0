//! The trainer's preprocessing on the simulator's demonstrations: offsets, contact segments,
//! end-effector actions and the split agree with what the simulator knows.

use tactile_config::{DataSection, SimConfig};
use tactile_recording::{Record, Recording};
use tactile_trainer::preprocess::{Split, preprocess};

fn demos(indices: &[u32], scale: f64) -> (Recording, u64) {
    let mut cfg = SimConfig::default();
    cfg.sim.seed = 9;
    let bytes = tactile_hil_sim::cli::demos_recording(&cfg, indices, scale).expect("demos");
    let rec = Recording::from_bytes(&bytes).expect("read");
    let truth_contact = rec
        .records
        .iter()
        .map(|r| match r {
            Record::Truth(t) => u64::from(t.in_contact),
            _ => 0,
        })
        .sum();
    (rec, truth_contact)
}

#[test]
fn preprocessing_finds_each_contact_and_the_motion_of_each_demonstration() {
    let set: Vec<u32> = vec![0, 4, 9, 13, 18, 22, 27, 33, 38, 44];
    let (rec, truth_contact) = demos(&set, 0.3);
    // Whole contacts as the split's unit (the paper's): one segment per contact.
    let whole = DataSection {
        split_block_s: 0.0,
        ..DataSection::default()
    };
    let data = preprocess(&rec, &whole).expect("preprocess");
    // One contact segment per demonstration.
    assert_eq!(data.segments.len(), set.len(), "{:?}", data.segments);
    let contact: usize = data.segments.iter().map(|s| s.end - s.start).sum();
    let rel = (contact as f64 - truth_contact as f64).abs() / truth_contact as f64;
    println!("in contact: {contact} by pressure, {truth_contact} by ground truth");
    // The threshold misses the lightest part of each touch and release, and the 1 Hz filter
    // (rise time ~0.3 s) delays both edges: about 0.1 s per edge of each contact.
    assert!(rel < 0.3, "{contact} vs {truth_contact}");
    // Off contact the tared readings are near zero (offsets right, drift followed).
    let off: Vec<_> = data
        .samples
        .iter()
        .filter(|s| s.segment.is_none())
        .collect();
    let mean_off = off.iter().map(|s| s.pressure).sum::<f64>() / off.len() as f64;
    assert!(mean_off.abs() < 3.0, "mean off-contact pressure {mean_off}");
    // Rotation demonstrations (0..21) roll about the finger x axis; translation ones slide
    // along it: the end-effector-frame actions say so.
    for (k, seg) in data.segments.iter().enumerate() {
        let (mut w_x, mut v_x, mut rest) = (0.0, 0.0, 0.0);
        for s in &data.samples[seg.start..seg.end] {
            w_x += s.twist_ee[3].abs();
            v_x += s.twist_ee[0].abs();
            rest += s.twist_ee[4].abs() + s.twist_ee[5].abs();
        }
        if set[k] < 21 {
            assert!(
                w_x > 3.0 * rest,
                "demo {}: w_x {w_x} vs others {rest}",
                set[k]
            );
        } else {
            assert!(v_x > 0.0, "demo {}", set[k]);
        }
    }
    // Tuples at every step, inside their segment, and every split used.
    for step in [29, 30, 31, 32, 33] {
        assert!(data.tuples.iter().any(|t| t.step == step));
    }
    for t in &data.tuples {
        let seg = data.samples[t.index[1]].segment.expect("in contact");
        assert_eq!(data.samples[t.index[0]].segment, Some(seg));
        assert_eq!(data.samples[t.index[2]].segment, Some(seg));
    }
    for split in [Split::Train, Split::Validation, Split::Test] {
        assert!(!data.tuples_of(split).is_empty(), "{split:?} has no tuples");
    }

    // The default split, by 2 s blocks: the same contacts, cut; far fewer contact samples in
    // contacts with nothing in training (with one contact per place, a contact held out whole
    // is a place never trained on; a contact of one block still can be); a tuple stays in one
    // contact and one split.
    let blocks = preprocess(&rec, &DataSection::default()).expect("preprocess");
    assert!(blocks.segments.len() > data.segments.len());
    let untrained = |d: &tactile_trainer::preprocess::Dataset| -> usize {
        let trained = |c: u32| {
            d.segments
                .iter()
                .any(|b| b.contact == c && b.split == Split::Train)
        };
        d.segments
            .iter()
            .filter(|b| !trained(b.contact))
            .map(|b| b.end - b.start)
            .sum()
    };
    println!(
        "contact samples of contacts never trained on: {} by whole contacts, {} by blocks",
        untrained(&data),
        untrained(&blocks)
    );
    assert!(2 * untrained(&blocks) < untrained(&data));
    for (c, whole) in data.segments.iter().enumerate() {
        let mine: Vec<_> = blocks
            .segments
            .iter()
            .filter(|b| b.contact as usize == c)
            .collect();
        assert_eq!(mine.first().map(|b| b.start), Some(whole.start));
        assert_eq!(mine.last().map(|b| b.end), Some(whole.end));
        assert!(mine.windows(2).all(|w| w[0].end == w[1].start));
        assert!(mine.iter().all(|b| b.contact as usize == c));
    }
    for t in &blocks.tuples {
        let seg =
            |i: usize| blocks.segments[blocks.samples[i].segment.expect("in contact") as usize];
        let (a, b, c) = (seg(t.index[0]), seg(t.index[1]), seg(t.index[2]));
        assert!(a.contact == b.contact && b.contact == c.contact, "{t:?}");
        assert!(a.split == b.split && b.split == c.split, "{t:?}");
    }
    let held: usize = [Split::Validation, Split::Test]
        .iter()
        .flat_map(|&s| blocks.runs(s))
        .map(|r| r.len())
        .sum();
    let all: usize = blocks.segments.iter().map(|s| s.end - s.start).sum();
    println!("{held} of {all} contact samples held out in blocks");
    assert!(held > all / 20 && held < all / 4, "{held} of {all}");

    // Samples a live recording lost (a gap in the sequence numbers) end a segment: no tuple's
    // step spans them.
    let mut lossy = rec.clone();
    let mid = (data.segments[2].start + data.segments[2].end) / 2;
    let lost = blocks.samples[mid].seq;
    lossy
        .records
        .retain(|r| !matches!(r, Record::Tactile(s) if (lost..lost + 5).contains(&s.seq)));
    let gaps = preprocess(&lossy, &DataSection::default()).expect("preprocess");
    for t in &gaps.tuples {
        let seq = t.index.map(|i| gaps.samples[i].seq);
        assert_eq!(
            seq[2] - seq[0],
            (t.index[2] - t.index[0]) as u64,
            "{t:?} spans the gap"
        );
    }
}

#[test]
fn recordings_that_cannot_train_are_refused_with_the_reason() {
    let (rec, _) = demos(&[0], 0.05);
    let mut no_robot = rec.clone();
    no_robot.records.retain(|r| !matches!(r, Record::Robot(_)));
    let e = preprocess(&no_robot, &DataSection::default()).unwrap_err();
    assert!(e.to_string().contains("no robot states"), "{e}");
    let mut short = rec.clone();
    short.records.truncate(50);
    let e = preprocess(&short, &DataSection::default()).unwrap_err();
    assert!(e.to_string().contains("tactile samples"), "{e}");
    let cfg = DataSection {
        contact_threshold: 1e6,
        ..DataSection::default()
    };
    let e = preprocess(&rec, &cfg).unwrap_err();
    assert!(e.to_string().contains("contact threshold"), "{e}");
    // One demonstration is one segment: validation and test cannot both have one.
    let whole = DataSection {
        split_block_s: 0.0,
        ..DataSection::default()
    };
    let e = preprocess(&rec, &whole).unwrap_err();
    assert!(e.to_string().contains("split is empty"), "{e}");
}
