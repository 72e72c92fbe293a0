//! The approximate geodesics against analytic surfaces, an independent all-pairs method, and
//! their own promises (determinism, bridges, errors).

use std::f64::consts::PI;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tactile_trainer::geodesic::{
    Bin, GeodesicError, GeodesicParams, Graph, bin_distances, bin_geodesics, knn_graph,
    shortest_paths, split_bins,
};

/// Radius of the test sphere and cylinder: 7 mm.
const R: f64 = 0.007;
/// Pairs closer than this are left out of the relative errors (3 mm).
const MIN_PAIR: f64 = 0.003;

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// Uniform on the sphere of radius `r` about `centre`.
fn sphere(n: usize, r: f64, centre: [f64; 3], rng: &mut ChaCha8Rng) -> Vec<[f64; 3]> {
    (0..n)
        .map(|_| {
            let z: f64 = rng.random_range(-1.0..1.0);
            let phi: f64 = rng.random_range(0.0..2.0 * PI);
            let s = (1.0 - z * z).sqrt();
            [
                centre[0] + r * s * phi.cos(),
                centre[1] + r * s * phi.sin(),
                centre[2] + r * z,
            ]
        })
        .collect()
}

fn great_circle(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let cross = [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ];
    let sin = (cross[0] * cross[0] + cross[1] * cross[1] + cross[2] * cross[2]).sqrt();
    R * sin.atan2(dot)
}

/// Uniform on the lateral surface of a cylinder of radius `R` along x, `length` long; returns the
/// points and their (x, angle) coordinates.
fn cylinder(n: usize, length: f64, rng: &mut ChaCha8Rng) -> (Vec<[f64; 3]>, Vec<(f64, f64)>) {
    let coords: Vec<(f64, f64)> = (0..n)
        .map(|_| {
            (
                rng.random_range(0.0..length),
                rng.random_range(0.0..2.0 * PI),
            )
        })
        .collect();
    let points = coords
        .iter()
        .map(|&(x, phi)| [x, R * phi.cos(), R * phi.sin()])
        .collect();
    (points, coords)
}

/// The cylinder's geodesic: a straight line on the unrolled surface, the shorter way round.
fn cylinder_geodesic(a: (f64, f64), b: (f64, f64)) -> f64 {
    let dphi = (a.1 - b.1).abs();
    let dphi = dphi.min(2.0 * PI - dphi);
    ((R * dphi).powi(2) + (a.0 - b.0).powi(2)).sqrt()
}

/// Standard normal (Box-Muller).
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u: f64 = 1.0 - rng.random::<f64>();
    let v: f64 = rng.random();
    (-2.0 * u.ln()).sqrt() * (2.0 * PI * v).cos()
}

fn noisy(points: &[[f64; 3]], sigma: f64, rng: &mut ChaCha8Rng) -> Vec<[f64; 3]> {
    points
        .iter()
        .map(|p| {
            [
                p[0] + sigma * gaussian(rng),
                p[1] + sigma * gaussian(rng),
                p[2] + sigma * gaussian(rng),
            ]
        })
        .collect()
}

/// Relative errors `(estimate - truth) / truth` of a bin against `truth(input a, input b)`,
/// over the pairs with truth above `MIN_PAIR`, and separately above `FAR_PAIR`.
struct Errors {
    mean: f64,
    bias: f64,
    p99: f64,
    max: f64,
    pairs: usize,
    far_mean: f64,
    far_max: f64,
}

/// Pairs at least this far apart (10 mm) are also summarised alone: over a few graph edges
/// (about 2 mm each here) a path cannot bend like the surface, so short pairs err most.
const FAR_PAIR: f64 = 0.010;

fn errors(bin: &Bin, truth: impl Fn(usize, usize) -> f64) -> Errors {
    let n = bin.len();
    let mut rel = Vec::new();
    let (mut far_sum, mut far_max, mut far_pairs) = (0.0, 0.0f64, 0usize);
    for a in 0..n {
        for b in a + 1..n {
            let t = truth(bin.indices[a], bin.indices[b]);
            if t <= MIN_PAIR {
                continue;
            }
            let e = (f64::from(bin.distances[a * n + b]) - t) / t;
            rel.push(e);
            if t > FAR_PAIR {
                far_sum += e.abs();
                far_max = far_max.max(e.abs());
                far_pairs += 1;
            }
        }
    }
    let pairs = rel.len();
    let bias = rel.iter().sum::<f64>() / pairs as f64;
    let mut abs: Vec<f64> = rel.iter().map(|e| e.abs()).collect();
    abs.sort_by(f64::total_cmp);
    Errors {
        mean: abs.iter().sum::<f64>() / pairs as f64,
        bias,
        p99: abs[pairs * 99 / 100],
        max: abs[pairs - 1],
        pairs,
        far_mean: far_sum / far_pairs as f64,
        far_max,
    }
}

fn one_bin(points: &[[f64; 3]], neighbours: usize) -> Result<Bin, GeodesicError> {
    let params = GeodesicParams {
        neighbours,
        bin_size: points.len(),
        threads: 0,
    };
    let start = Instant::now();
    let mut bins = bin_geodesics(points, &params, 1)?;
    println!(
        "  {} points, k = {neighbours}: {:.3} s",
        points.len(),
        start.elapsed().as_secs_f64()
    );
    assert_eq!(bins.len(), 1);
    Ok(bins.remove(0))
}

fn report(name: &str, e: &Errors) {
    println!(
        "{name}: |rel err| over {} pairs > 3 mm: mean {:.2} %, 99th percentile {:.2} %, max \
         {:.2} % (mean signed {:+.2} %); pairs > 10 mm: mean {:.2} %, max {:.2} %",
        e.pairs,
        100.0 * e.mean,
        100.0 * e.p99,
        100.0 * e.max,
        100.0 * e.bias,
        100.0 * e.far_mean,
        100.0 * e.far_max,
    );
}

/// Bounds on the errors, about twice the measured ones (the data are seeded; the margin is for
/// other sampling). The maxima are a few pairs beside a gap in the random points, where the
/// graph path detours round it; mean and percentile are the real measure.
fn assert_errors(e: &Errors, mean: f64, p99: f64, max: f64, far_max: f64) {
    assert!(e.mean < mean, "mean {} >= {mean}", e.mean);
    assert!(e.p99 < p99, "99th percentile {} >= {p99}", e.p99);
    assert!(e.max < max, "max {} >= {max}", e.max);
    assert!(
        e.far_max < far_max,
        "max beyond 10 mm {} >= {far_max}",
        e.far_max
    );
}

fn assert_matrix(bin: &Bin) {
    let n = bin.len();
    assert_eq!(bin.distances.len(), n * n);
    for a in 0..n {
        assert_eq!(bin.distances[a * n + a], 0.0);
        for b in 0..n {
            let d = bin.distances[a * n + b];
            assert!(d.is_finite() && d >= 0.0, "d[{a}][{b}] = {d}");
            assert_eq!(d, bin.distances[b * n + a]);
        }
    }
}

#[test]
fn sphere_geodesics_follow_great_circles() {
    let points = sphere(2000, R, [0.0; 3], &mut rng(11));
    let truth = |a: usize, b: usize| great_circle(&points[a], &points[b]);

    let bin = one_bin(&points, 18).unwrap();
    assert_matrix(&bin);
    assert_eq!(bin.bridges, 0);
    let clean = errors(&bin, truth);
    report("sphere r 7 mm, 2000 points", &clean);
    assert_errors(&clean, 0.04, 0.12, 0.7, 0.2);

    let shaken = noisy(&points, 0.0002, &mut rng(12));
    let bin = one_bin(&shaken, 18).unwrap();
    assert_matrix(&bin);
    let noise = errors(&bin, truth);
    report("sphere with 0.2 mm noise", &noise);
    assert_errors(&noise, 0.08, 0.3, 1.0, 0.35);
}

#[test]
fn cylinder_geodesics_follow_the_unrolled_surface() {
    let (points, coords) = cylinder(2000, 0.030, &mut rng(21));
    let truth = |a: usize, b: usize| cylinder_geodesic(coords[a], coords[b]);

    let bin = one_bin(&points, 18).unwrap();
    assert_matrix(&bin);
    let clean = errors(&bin, truth);
    report("cylinder r 7 mm x 30 mm, 2000 points", &clean);
    assert_errors(&clean, 0.04, 0.12, 1.5, 0.4);

    let shaken = noisy(&points, 0.0002, &mut rng(22));
    let bin = one_bin(&shaken, 18).unwrap();
    assert_matrix(&bin);
    let noise = errors(&bin, truth);
    report("cylinder with 0.2 mm noise", &noise);
    assert_errors(&noise, 0.08, 0.3, 1.5, 0.45);
}

/// Floyd-Warshall over the same graph, independent of the Dijkstra code.
fn floyd_warshall(graph: &Graph) -> Vec<f64> {
    let n = graph.len();
    let mut d = vec![f64::INFINITY; n * n];
    for i in 0..n {
        d[i * n + i] = 0.0;
        for (j, w) in graph.neighbours(i) {
            d[i * n + j] = d[i * n + j].min(w);
        }
    }
    for m in 0..n {
        for i in 0..n {
            let dim = d[i * n + m];
            if dim.is_infinite() {
                continue;
            }
            for j in 0..n {
                let through = dim + d[m * n + j];
                if through < d[i * n + j] {
                    d[i * n + j] = through;
                }
            }
        }
    }
    d
}

#[test]
fn dijkstra_equals_floyd_warshall() {
    // 200 random points in a 20 mm cube; small k leaves the graph in pieces, larger joins it.
    let mut r = rng(31);
    let points: Vec<[f64; 3]> = (0..200)
        .map(|_| {
            [
                r.random_range(0.0..0.02),
                r.random_range(0.0..0.02),
                r.random_range(0.0..0.02),
            ]
        })
        .collect();
    for k in [2, 4, 10] {
        let graph = knn_graph(&points, k).unwrap();
        let reference = floyd_warshall(&graph);
        let n = points.len();
        let mut row = vec![0.0; n];
        let (mut worst, mut unreachable) = (0.0f64, 0usize);
        for s in 0..n {
            shortest_paths(&graph, s, &mut row);
            for t in 0..n {
                let (a, b) = (row[t], reference[s * n + t]);
                if b.is_infinite() {
                    assert!(a.is_infinite(), "k {k}: {s}->{t} {a} vs unreachable");
                    unreachable += 1;
                } else {
                    worst = worst.max((a - b).abs());
                }
            }
        }
        println!(
            "k = {k}: {} components, {unreachable} unreachable pairs, max |Dijkstra - Floyd-Warshall| = {worst:.2e} m",
            graph.component_count()
        );
        assert!(worst <= 1e-9, "k {k}: {worst}");

        // Through the bin path too (f32, symmetrised) when no bridge is needed.
        if graph.component_count() == 1 {
            let indices: Vec<usize> = (0..n).collect();
            let params = GeodesicParams {
                neighbours: k,
                bin_size: n,
                threads: 2,
            };
            let bin = bin_distances(&points, &indices, &params).unwrap();
            assert_eq!(bin.bridges, 0);
            for (d, r) in bin.distances.iter().zip(&reference) {
                assert!((f64::from(*d) - r).abs() <= 1e-6 * r.max(1e-3));
            }
        }
    }
}

#[test]
fn same_seed_same_bins_whatever_the_threads() {
    let (points, _) = cylinder(3000, 0.030, &mut rng(41));
    let params = |threads| GeodesicParams {
        neighbours: 12,
        bin_size: 1000,
        threads,
    };
    let a = bin_geodesics(&points, &params(2), 7).unwrap();
    let b = bin_geodesics(&points, &params(2), 7).unwrap();
    let one = bin_geodesics(&points, &params(1), 7).unwrap();
    let other = bin_geodesics(&points, &params(2), 8).unwrap();
    assert_eq!(a.len(), 3);
    assert_eq!(a, b);
    assert_eq!(a, one);
    assert_ne!(a[0].indices, other[0].indices);
    // The bins partition the points.
    let mut all: Vec<usize> = a.iter().flat_map(|bin| bin.indices.clone()).collect();
    all.sort_unstable();
    assert_eq!(all, (0..3000).collect::<Vec<_>>());
}

#[test]
fn partial_bin_is_kept_from_half_a_bin() {
    let (points, _) = cylinder(2500, 0.030, &mut rng(51));
    let params = GeodesicParams {
        neighbours: 8,
        bin_size: 1000,
        threads: 0,
    };
    let bins = bin_geodesics(&points, &params, 3).unwrap();
    assert_eq!(
        bins.iter().map(Bin::len).collect::<Vec<_>>(),
        vec![1000, 1000, 500]
    );
    assert_matrix(&bins[2]);
    let bins = bin_geodesics(&points[..2499], &params, 3).unwrap();
    assert_eq!(
        bins.iter().map(Bin::len).collect::<Vec<_>>(),
        vec![1000, 1000]
    );
    assert_eq!(split_bins(2499, 1000, 3).concat().len(), 2000);
}

#[test]
fn far_clusters_are_bridged() {
    let mut points = sphere(300, R, [0.0; 3], &mut rng(61));
    points.extend(sphere(300, R, [0.1, 0.0, 0.0], &mut rng(62)));
    let graph = knn_graph(&points, 10).unwrap();
    assert_eq!(graph.component_count(), 2);
    let params = GeodesicParams {
        neighbours: 10,
        bin_size: 600,
        threads: 2,
    };
    let bins = bin_geodesics(&points, &params, 5).unwrap();
    assert_eq!(bins.len(), 1);
    let bin = &bins[0];
    println!("two clusters 100 mm apart: {} bridge(s)", bin.bridges);
    assert_eq!(bin.bridges, 1);
    assert_matrix(bin);
    let n = bin.len();
    let side = |a: usize| bin.indices[a] >= 300;
    for a in 0..n {
        for b in 0..n {
            let d = f64::from(bin.distances[a * n + b]);
            if side(a) != side(b) {
                // At least the gap between the spheres, at most gap + two half circumferences.
                assert!(d >= 0.1 - 2.0 * R - 1e-6, "{d}");
                assert!(d <= 0.1 + 2.0 * PI * R * 1.1, "{d}");
            } else {
                assert!(d <= PI * R * 1.2, "{d}");
            }
        }
    }
}

#[test]
fn duplicate_points_do_not_break_the_graph() {
    let mut points = sphere(500, R, [0.0; 3], &mut rng(71));
    let (p, q) = (points[3], points[4]);
    points.extend(std::iter::repeat_n(p, 100));
    points.extend(std::iter::repeat_n(q, 50));
    // And an exact copy of everything: every point has a twin at distance 0.
    let twins = points.clone();
    points.extend(twins);
    let n = points.len();
    let params = GeodesicParams {
        neighbours: 18,
        bin_size: n,
        threads: 2,
    };
    let bin = bin_geodesics(&points, &params, 9).unwrap().remove(0);
    println!("{n} points with duplicates: {} bridge(s)", bin.bridges);
    assert_matrix(&bin);
    // Equal points are at distance 0 from each other.
    let position: Vec<usize> = {
        let mut pos = vec![0; n];
        for (a, &i) in bin.indices.iter().enumerate() {
            pos[i] = a;
        }
        pos
    };
    assert_eq!(bin.distance(position[3], position[500]), Some(0.0));
    assert_eq!(bin.distance(position[600], position[650 + 600]), Some(0.0));
    // All identical: one clump, every distance zero.
    let same = vec![[0.001, 0.002, 0.003]; 64];
    let params = GeodesicParams {
        neighbours: 18,
        bin_size: 64,
        threads: 1,
    };
    let bin = bin_geodesics(&same, &params, 1).unwrap().remove(0);
    assert!(bin.distances.iter().all(|&d| d == 0.0));
}

#[test]
fn errors_say_what_is_wrong() {
    let (points, _) = cylinder(100, 0.030, &mut rng(81));
    let params = |neighbours, bin_size| GeodesicParams {
        neighbours,
        bin_size,
        threads: 1,
    };

    let e = bin_geodesics(&points, &params(18, 2310), 0).unwrap_err();
    println!("{e}");
    assert!(matches!(
        e,
        GeodesicError::TooFewPoints {
            points: 100,
            bin_size: 2310
        }
    ));
    assert!(e.to_string().contains("too-small bin"));

    let e = bin_geodesics(&points, &params(0, 50), 0).unwrap_err();
    println!("{e}");
    assert!(matches!(e, GeodesicError::ZeroNeighbours));

    let e = bin_geodesics(&points, &params(50, 50), 0).unwrap_err();
    println!("{e}");
    assert!(matches!(
        e,
        GeodesicError::TooManyNeighbours {
            neighbours: 50,
            points: 50
        }
    ));
    // 100 points in bins of 60: the partial bin of 40 is kept and is too small for k = 45.
    let e = bin_geodesics(&points, &params(45, 60), 0).unwrap_err();
    println!("{e}");
    assert!(matches!(
        e,
        GeodesicError::TooManyNeighbours {
            neighbours: 45,
            points: 40
        }
    ));

    let e = bin_geodesics(&points, &params(18, 0), 0).unwrap_err();
    println!("{e}");
    assert!(matches!(e, GeodesicError::ZeroBinSize));

    let mut bad = points.clone();
    bad[42][1] = f64::NAN;
    bad[77][0] = f64::INFINITY;
    let e = bin_geodesics(&bad, &params(18, 50), 0).unwrap_err();
    println!("{e}");
    assert!(matches!(e, GeodesicError::NonFinitePoint { index: 42, .. }));
    assert!(e.to_string().contains("point 42"));
    let e = knn_graph(&bad, 5).unwrap_err();
    assert!(matches!(e, GeodesicError::NonFinitePoint { index: 42, .. }));
    let e = bin_distances(&bad, &[1, 2, 77, 3, 4, 5, 6], &params(3, 7)).unwrap_err();
    assert!(matches!(e, GeodesicError::NonFinitePoint { index: 77, .. }));

    let e = bin_distances(&points, &[1, 2, 300], &params(1, 3)).unwrap_err();
    println!("{e}");
    assert!(matches!(
        e,
        GeodesicError::IndexOutOfRange {
            index: 300,
            points: 100
        }
    ));

    assert!(matches!(
        knn_graph(&points, 0),
        Err(GeodesicError::ZeroNeighbours)
    ));
    assert!(matches!(
        knn_graph(&points[..5], 5),
        Err(GeodesicError::TooManyNeighbours {
            neighbours: 5,
            points: 5
        })
    ));
}

/// One bin at the paper's size on a BioTac-like finger (cylinder r 5.08 mm with a hemispherical
/// tip), timed; 24 such bins are the paper's 55,431 points. A timing, so only on demand, in
/// release: `cargo test --release -p tactile-trainer --test geodesic -- --ignored --nocapture`.
#[test]
#[ignore = "timing; run in release with --ignored --nocapture"]
fn paper_sized_bin() {
    let rb = 0.00508;
    let mut r = rng(91);
    let length = 0.015;
    // Areas: cylinder 2 pi r L, hemisphere 2 pi r^2; sample each in proportion.
    let cylinder_share = length / (length + rb);
    let points: Vec<[f64; 3]> = (0..2310)
        .map(|_| {
            if r.random::<f64>() < cylinder_share {
                let x = r.random_range(-length..0.0);
                let phi = r.random_range(0.0..2.0 * PI);
                [x, rb * phi.cos(), rb * phi.sin()]
            } else {
                let z: f64 = r.random_range(0.0..1.0);
                let phi = r.random_range(0.0..2.0 * PI);
                let s = (1.0 - z * z).sqrt();
                [rb * z, rb * s * phi.cos(), rb * s * phi.sin()]
            }
        })
        .collect();
    let points = noisy(&points, 0.0002, &mut r);
    for threads in [1, 0] {
        let params = GeodesicParams {
            threads,
            ..GeodesicParams::default()
        };
        let start = Instant::now();
        let bins = bin_geodesics(&points, &params, 1).unwrap();
        let seconds = start.elapsed().as_secs_f64();
        println!(
            "one 2310-point bin, k = 18, threads = {threads}: {seconds:.3} s (24 bins: about {:.1} s)",
            24.0 * seconds
        );
        assert_eq!(bins.len(), 1);
        assert_matrix(&bins[0]);
    }
}
