//! The simulator's costs: one tactile sample in contact (contact + electrodes), one robot tick
//! (kinematics + DLS + collision check), and a short demonstration run without I/O, from which
//! the speed of `tactile-sim demos` as a multiple of real time follows.
//!
//! `cargo bench -p tactile-hil-sim --bench sim`

// criterion's macros generate undocumented public items.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use tactile_config::SimConfig;
use tactile_hil_sim::arm::Twist;
use tactile_hil_sim::demo;
use tactile_hil_sim::world::World;

fn bench(c: &mut Criterion) {
    let cfg = SimConfig::default();
    let mut w = World::new(&cfg).expect("world");
    w.place_contact(-0.006, 0.3, 2.0).expect("place");
    c.bench_function("tactile sample in contact (biotac)", |b| {
        b.iter(|| black_box(w.sample(0)))
    });
    let xi = Twist::new(0.0, 0.001, 0.0, 0.01, 0.0, 0.0);
    let mut w2 = w.clone();
    c.bench_function("robot tick (kinematics, DLS, collision check)", |b| {
        b.iter(|| {
            black_box(w2.step(&xi));
        })
    });
    let mut group = c.benchmark_group("demonstrations");
    group.sample_size(10);
    group.bench_function("demos 0 and 30 at scale 0.2, no I/O", |b| {
        b.iter(|| {
            let mut world = World::new(&cfg).expect("world");
            let stats = demo::run(&mut world, [0, 30], 0.2, 1, |e| {
                black_box(e);
                Ok::<(), ()>(())
            })
            .expect("demos");
            black_box(stats)
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
