//! Approximate skin geodesics between estimated contact points (the paper's `g_{a,b}`).
//!
//! The MDS loss wants the distance *along the skin* between two contact points, not the chord
//! through the finger. The paper approximates it as the shortest path in an `M`-nearest-neighbour
//! graph over the 3-D contact points (`M = 18`): the skin is curved globally but flat over a
//! neighbourhood, so short edges follow the surface and sums of them follow its geodesics.
//! Instead of one `N x N` matrix over all `N = 55431` points it splits the points at random into
//! bins of `N' = 2310` and computes one matrix per bin, over that bin's points only; a training
//! pair always takes both points from the same bin (DESIGN.md §4).
//!
//! The steps, each public so it can be tested alone:
//!
//! 1. [`split_bins`]: shuffle the point indices with a seeded [`ChaCha8Rng`] and cut them into
//!    bins of `bin_size`. The last, partial bin is kept (smaller) if it holds at least half a bin,
//!    and dropped otherwise: a bin much smaller than the others has fewer points per area, so its
//!    graph paths are coarser, and fewer than `bin_size / 2` points are left out.
//! 2. [`knn_graph`]: the symmetric k-nearest-neighbour graph of one bin's points (an edge where
//!    either point is among the other's `k` nearest, weighted by the Euclidean distance), with a
//!    [`kiddo::ImmutableKdTree`], which also copes with many equal points.
//! 3. If that graph falls apart (a sparse patch, far outliers, or a clump of identical points that
//!    are all each other's nearest neighbours), the components are joined by *bridges*: the
//!    shortest Euclidean edge between two components is added, repeatedly, until one component
//!    is left (a minimum spanning tree over the components). A bridge is a chord, not a path on
//!    the skin, so distances across it are approximate too; [`Bin::bridges`] counts them, and a
//!    caller may want to warn when it is not zero.
//! 4. [`shortest_paths`]: Dijkstra with a binary heap from every point of the bin, in parallel over
//!    the sources (`threads` workers pulling blocks of rows; each row depends only on its source,
//!    so the result does not depend on the thread count), then `(d_ij + d_ji) / 2`, stored as a
//!    row-major `f32` matrix ([`Bin::distances`]).
//!
//! Cost: one bin is `N'` Dijkstra runs over `N'` vertices and at most `N' M` edges, about a
//! second of one core in a release build for the paper's sizes (so the paper's 55,431 points,
//! 23 full bins and a kept last bin of 2301, take well under a minute on two cores). The
//! matrices are the memory: `N'^2` `f32`, 21 MB for 2310 points, about 0.5 GB for 24 bins.
//! [`bin_geodesics`] returns all bins at once; a caller that wants one bin in memory at a time
//! uses [`split_bins`] and [`bin_distances`] itself.

use std::cmp::Ordering;
use std::collections::BinaryHeap;
use std::num::NonZero;
use std::sync::{Mutex, PoisonError};

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

/// Parameters of the approximate geodesics; [`Default`] is the paper's (`M = 18`, `N' = 2310`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GeodesicParams {
    /// Nearest neighbours per point in the graph (the paper's `M`, 18).
    pub neighbours: usize,
    /// Points per bin, i.e. per geodesic matrix (the paper's `N'`, 2310).
    pub bin_size: usize,
    /// Worker threads for the shortest paths; 0: one per available core.
    pub threads: usize,
}

impl Default for GeodesicParams {
    fn default() -> Self {
        Self {
            neighbours: 18,
            bin_size: 2310,
            threads: 0,
        }
    }
}

impl From<&tactile_config::GeodesicSection> for GeodesicParams {
    fn from(section: &tactile_config::GeodesicSection) -> Self {
        let size = |v: u32| usize::try_from(v).unwrap_or(usize::MAX);
        Self {
            neighbours: size(section.neighbours),
            bin_size: size(section.bin_size),
            threads: size(section.threads),
        }
    }
}

/// Why geodesics could not be computed.
#[derive(Debug, Clone, thiserror::Error)]
pub enum GeodesicError {
    /// `bin_size` is zero.
    #[error(
        "geodesics: bin_size is 0; set geodesic.bin_size to the number of points per geodesic \
         matrix (the paper uses 2310)"
    )]
    ZeroBinSize,
    /// Fewer points than one bin.
    #[error(
        "geodesics: too-small bin: {points} contact points cannot fill one bin of {bin_size}; \
         record more contact data or lower geodesic.bin_size"
    )]
    TooFewPoints {
        /// Points given.
        points: usize,
        /// Points per bin asked for.
        bin_size: usize,
    },
    /// `neighbours` is zero.
    #[error(
        "geodesics: neighbours is 0; the nearest-neighbour graph needs at least one neighbour \
         per point (the paper uses 18)"
    )]
    ZeroNeighbours,
    /// `neighbours` is not below the number of points of a bin (or graph).
    #[error(
        "geodesics: neighbours = {neighbours} is not below the {points} points of a bin, so a \
         point cannot have that many neighbours; lower geodesic.neighbours or raise \
         geodesic.bin_size"
    )]
    TooManyNeighbours {
        /// Neighbours asked for.
        neighbours: usize,
        /// Points in the bin (or graph).
        points: usize,
    },
    /// A contact point has a NaN or infinite coordinate.
    #[error(
        "geodesics: contact point {index} is not finite ({point:?}); drop or repair the \
         samples whose contact estimate failed before computing geodesics"
    )]
    NonFinitePoint {
        /// Index of the point in the input.
        index: usize,
        /// Its coordinates.
        point: [f64; 3],
    },
    /// A bin names a point that does not exist.
    #[error(
        "geodesics: bin index {index} is out of range for {points} contact points; build bins \
         with split_bins over the same points"
    )]
    IndexOutOfRange {
        /// The index in the bin.
        index: usize,
        /// Points given.
        points: usize,
    },
}

/// An undirected weighted graph over points `0..len()`, in compressed sparse rows.
///
/// Built by [`knn_graph`]; every edge is stored in both directions with the same weight, each
/// vertex's neighbours sorted by index and without repeats.
#[derive(Debug, Clone, PartialEq)]
pub struct Graph {
    /// `offsets[v]..offsets[v + 1]` indexes `targets` and `weights` for vertex `v`.
    offsets: Vec<usize>,
    targets: Vec<usize>,
    weights: Vec<f64>,
}

impl Graph {
    /// Number of vertices.
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// Whether the graph has no vertex.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Number of undirected edges.
    pub fn edge_count(&self) -> usize {
        self.targets.len() / 2
    }

    /// The neighbours of `vertex` with the edge weights, by increasing index (none if `vertex`
    /// is not a vertex).
    pub fn neighbours(&self, vertex: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let range = match (self.offsets.get(vertex), self.offsets.get(vertex + 1)) {
            (Some(&start), Some(&end)) => start..end,
            _ => 0..0,
        };
        let targets = self.targets.get(range.clone()).unwrap_or(&[]);
        let weights = self.weights.get(range).unwrap_or(&[]);
        targets.iter().copied().zip(weights.iter().copied())
    }

    /// Number of connected components (0 for an empty graph).
    pub fn component_count(&self) -> usize {
        self.components().1
    }

    /// Component label of every vertex (labels `0..count`, in order of first vertex) and count.
    fn components(&self) -> (Vec<usize>, usize) {
        let n = self.len();
        let mut label = vec![usize::MAX; n];
        let mut count = 0;
        let mut stack = Vec::new();
        for start in 0..n {
            if label[start] != usize::MAX {
                continue;
            }
            label[start] = count;
            stack.push(start);
            while let Some(v) = stack.pop() {
                for (w, _) in self.neighbours(v) {
                    if label[w] == usize::MAX {
                        label[w] = count;
                        stack.push(w);
                    }
                }
            }
            count += 1;
        }
        (label, count)
    }

    /// A graph over `n` vertices with the given undirected edges (`i != j`, both `< n`); repeats
    /// are merged, the weight taken from `points`.
    fn from_edges(points: &[[f64; 3]], mut pairs: Vec<(usize, usize)>) -> Self {
        let n = points.len();
        let reversed: Vec<(usize, usize)> = pairs.iter().map(|&(i, j)| (j, i)).collect();
        pairs.extend(reversed);
        pairs.retain(|&(i, j)| i != j && i < n && j < n);
        pairs.sort_unstable();
        pairs.dedup();
        let mut offsets = Vec::with_capacity(n + 1);
        offsets.push(0);
        let mut targets = Vec::with_capacity(pairs.len());
        let mut weights = Vec::with_capacity(pairs.len());
        let mut next = pairs.iter().peekable();
        for v in 0..n {
            while let Some(&&(i, j)) = next.peek() {
                if i != v {
                    break;
                }
                targets.push(j);
                weights.push(euclidean(&points[i], &points[j]));
                next.next();
            }
            offsets.push(targets.len());
        }
        Self {
            offsets,
            targets,
            weights,
        }
    }

    /// The undirected edges `(i, j)` with `i < j`.
    fn edges(&self) -> Vec<(usize, usize)> {
        (0..self.len())
            .flat_map(|i| self.neighbours(i).map(move |(j, _)| (i, j)))
            .filter(|&(i, j)| i < j)
            .collect()
    }
}

/// Euclidean distance; exactly symmetric in its arguments.
fn euclidean(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    let dz = a[2] - b[2];
    (dx * dx + dy * dy + dz * dz).sqrt()
}

/// The first non-finite point, as an error naming `index_of(position)`.
fn check_finite(
    points: &[[f64; 3]],
    index_of: impl Fn(usize) -> usize,
) -> Result<(), GeodesicError> {
    match points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        Some(position) => Err(GeodesicError::NonFinitePoint {
            index: index_of(position),
            point: points[position],
        }),
        None => Ok(()),
    }
}

/// `k` must be in `1..points`.
fn check_neighbours(k: usize, points: usize) -> Result<(), GeodesicError> {
    if k == 0 {
        Err(GeodesicError::ZeroNeighbours)
    } else if k >= points {
        Err(GeodesicError::TooManyNeighbours {
            neighbours: k,
            points,
        })
    } else {
        Ok(())
    }
}

/// The symmetric `k`-nearest-neighbour graph of `points`.
///
/// `i` and `j` are joined when either is among the other's `k` nearest points (Euclidean, found
/// with a k-d tree), with the Euclidean distance as weight. Equal points are neighbours at
/// distance 0; among equally near candidates the tree's order decides, deterministically. The
/// graph may be disconnected; [`bin_geodesics`] joins its components.
///
/// # Errors
///
/// [`GeodesicError::ZeroNeighbours`] and [`GeodesicError::TooManyNeighbours`] unless
/// `0 < k < points.len()`; [`GeodesicError::NonFinitePoint`] for a NaN or infinite coordinate.
pub fn knn_graph(points: &[[f64; 3]], k: usize) -> Result<Graph, GeodesicError> {
    check_neighbours(k, points.len())?;
    check_finite(points, |i| i)?;
    let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(points);
    // The point itself is (usually) its own nearest neighbour: ask for one more and skip it.
    let wanted = NonZero::new(k + 1).unwrap_or(NonZero::<usize>::MIN);
    let mut pairs = Vec::with_capacity(points.len() * k);
    for (i, point) in points.iter().enumerate() {
        let found = tree.nearest_n::<SquaredEuclidean>(point, wanted);
        pairs.extend(
            found
                .iter()
                .filter_map(|nn| usize::try_from(nn.item).ok())
                .filter(|&j| j != i)
                .take(k)
                .map(|j| (i.min(j), i.max(j))),
        );
    }
    Ok(Graph::from_edges(points, pairs))
}

/// Joins the components of `graph` (over `points`) with the shortest Euclidean edges between
/// them; returns the joined graph and the number of bridges added (components - 1).
///
/// Prim's algorithm over the components: starting from the component of vertex 0, repeatedly
/// add the shortest edge from the joined part to any other component, then that component.
/// This gives the same bridges as repeatedly adding the shortest edge between any two
/// components (both are a minimum spanning tree of the components; ties go to the lower index).
/// `O(n^2)` distance evaluations, only when the graph is disconnected.
fn connect_components(points: &[[f64; 3]], graph: Graph) -> (Graph, usize) {
    let (label, count) = graph.components();
    if count <= 1 {
        return (graph, 0);
    }
    let n = points.len();
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); count];
    for (v, &c) in label.iter().enumerate() {
        members[c].push(v);
    }
    let mut joined = vec![false; n];
    // For each vertex outside: distance to the joined part and the joined vertex reaching it.
    let mut best = vec![(f64::INFINITY, 0usize); n];
    let add = |component: usize, joined: &mut [bool], best: &mut [(f64, usize)]| {
        for &m in &members[component] {
            joined[m] = true;
        }
        for v in 0..n {
            if joined[v] {
                continue;
            }
            for &m in &members[component] {
                let d = euclidean(&points[v], &points[m]);
                if d < best[v].0 {
                    best[v] = (d, m);
                }
            }
        }
    };
    add(0, &mut joined, &mut best);
    let mut bridges = Vec::with_capacity(count - 1);
    for _ in 1..count {
        let mut pick: Option<usize> = None;
        for v in 0..n {
            if !joined[v] && pick.is_none_or(|p| best[v].0 < best[p].0) {
                pick = Some(v);
            }
        }
        let Some(v) = pick else { break };
        bridges.push((v, best[v].1));
        add(label[v], &mut joined, &mut best);
    }
    let added = bridges.len();
    let mut edges = graph.edges();
    edges.extend(bridges);
    (Graph::from_edges(points, edges), added)
}

/// A Dijkstra heap entry, ordered so that [`BinaryHeap`] pops the smallest distance first.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Entry {
    distance: f64,
    vertex: usize,
}

impl Eq for Entry {}

impl Ord for Entry {
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .distance
            .total_cmp(&self.distance)
            .then_with(|| other.vertex.cmp(&self.vertex))
    }
}

impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// Dijkstra from `source` into `dist` (`dist.len() == graph.len()`, `source < graph.len()`),
/// reusing `heap`.
fn dijkstra(graph: &Graph, source: usize, dist: &mut [f64], heap: &mut BinaryHeap<Entry>) {
    dist.fill(f64::INFINITY);
    heap.clear();
    dist[source] = 0.0;
    heap.push(Entry {
        distance: 0.0,
        vertex: source,
    });
    while let Some(Entry { distance, vertex }) = heap.pop() {
        if distance > dist[vertex] {
            continue; // a stale entry: the vertex was reached shorter since
        }
        let (start, end) = (graph.offsets[vertex], graph.offsets[vertex + 1]);
        for (&w, &weight) in graph.targets[start..end]
            .iter()
            .zip(&graph.weights[start..end])
        {
            let through = distance + weight;
            if through < dist[w] {
                dist[w] = through;
                heap.push(Entry {
                    distance: through,
                    vertex: w,
                });
            }
        }
    }
}

/// Shortest-path distances from `source` to every vertex of `graph` (Dijkstra, binary heap),
/// written to `out[v]`; `f64::INFINITY` where `v` is unreachable.
///
/// `out` should have [`Graph::len`] entries. Entries past the graph's vertices are set to
/// infinity (no such vertex is reachable), vertices past `out`'s end are not reported, and a
/// `source` that is not a vertex reaches nothing (all infinity).
pub fn shortest_paths(graph: &Graph, source: usize, out: &mut [f64]) {
    let n = graph.len();
    if source >= n {
        out.fill(f64::INFINITY);
        return;
    }
    let mut heap = BinaryHeap::new();
    if out.len() >= n {
        let (inside, past) = out.split_at_mut(n);
        dijkstra(graph, source, inside, &mut heap);
        past.fill(f64::INFINITY);
    } else {
        let mut dist = vec![f64::INFINITY; n];
        dijkstra(graph, source, &mut dist, &mut heap);
        let len = out.len();
        out.copy_from_slice(&dist[..len]);
    }
}

/// Rows of the distance matrix per unit of work handed to a thread.
const ROWS_PER_TASK: usize = 8;

/// All-pairs shortest paths as a row-major `f32` matrix, symmetrised as `(d_ij + d_ji) / 2`.
fn all_pairs(graph: &Graph, threads: usize) -> Vec<f32> {
    let n = graph.len();
    let mut matrix = vec![0.0f32; n * n];
    if n == 0 {
        return matrix;
    }
    let tasks = Mutex::new(matrix.chunks_mut(ROWS_PER_TASK * n).enumerate());
    let work = || {
        let mut dist = vec![f64::INFINITY; n];
        let mut heap = BinaryHeap::new();
        loop {
            let next = tasks.lock().unwrap_or_else(PoisonError::into_inner).next();
            let Some((task, block)) = next else { break };
            for (r, row) in block.chunks_mut(n).enumerate() {
                dijkstra(graph, task * ROWS_PER_TASK + r, &mut dist, &mut heap);
                for (o, &d) in row.iter_mut().zip(&dist) {
                    *o = d as f32;
                }
            }
        }
    };
    let threads = if threads == 0 {
        std::thread::available_parallelism().map_or(1, NonZero::get)
    } else {
        threads
    };
    let workers = threads.clamp(1, n.div_ceil(ROWS_PER_TASK));
    std::thread::scope(|scope| {
        for w in 1..workers {
            // A helper that cannot be started leaves its share to the others: the calling
            // thread works too, so the matrix is complete either way.
            let _ = std::thread::Builder::new()
                .name(format!("geodesic-{w}"))
                .spawn_scoped(scope, work);
        }
        work();
    });
    for i in 0..n {
        matrix[i * n + i] = 0.0;
        for j in i + 1..n {
            let mean = (f64::from(matrix[i * n + j]) + f64::from(matrix[j * n + i])) * 0.5;
            matrix[i * n + j] = mean as f32;
            matrix[j * n + i] = mean as f32;
        }
    }
    matrix
}

/// One bin: a random subset of the contact points and the approximate geodesic distances
/// between them.
#[derive(Debug, Clone, PartialEq)]
pub struct Bin {
    /// Indices of the bin's points in the input, in bin order (row `a` of [`Bin::distances`]
    /// is point `indices[a]`).
    pub indices: Vec<usize>,
    /// Row-major `len x len` geodesic distances in metres: symmetric, zero diagonal, finite.
    pub distances: Vec<f32>,
    /// Edges added to join a disconnected nearest-neighbour graph (0 when it was connected).
    pub bridges: usize,
}

impl Bin {
    /// Number of points in the bin.
    pub fn len(&self) -> usize {
        self.indices.len()
    }

    /// Whether the bin has no point.
    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }

    /// Distance between the bin's points `a` and `b` (positions in the bin, not input indices).
    pub fn distance(&self, a: usize, b: usize) -> Option<f32> {
        let n = self.len();
        if a >= n || b >= n {
            return None;
        }
        self.distances.get(a * n + b).copied()
    }

    /// Distances from the bin's point `a` to all of the bin's points.
    pub fn row(&self, a: usize) -> Option<&[f32]> {
        let n = self.len();
        if a >= n {
            return None;
        }
        self.distances.get(a * n..(a + 1) * n)
    }
}

/// The random bins of [`bin_geodesics`]: `0..count` shuffled with `ChaCha8Rng` seeded by `seed`,
/// cut into bins of `bin_size`.
///
/// The last, partial bin is kept (with fewer points) when it has at least `bin_size / 2`
/// points (rounded up), otherwise its points are left out. No bin when `bin_size` is 0 or
/// `count` is below `bin_size / 2`.
pub fn split_bins(count: usize, bin_size: usize, seed: u64) -> Vec<Vec<usize>> {
    if bin_size == 0 {
        return Vec::new();
    }
    let mut order: Vec<usize> = (0..count).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    order
        .chunks(bin_size)
        .filter(|bin| 2 * bin.len() >= bin_size)
        .map(<[usize]>::to_vec)
        .collect()
}

/// The geodesic matrix of one bin: the points `indices` of `points`, their `neighbours`-nearest
/// graph, bridges if it is disconnected, and all-pairs shortest paths on `threads` workers.
///
/// # Errors
///
/// [`GeodesicError::IndexOutOfRange`] for an index past `points`;
/// [`GeodesicError::NonFinitePoint`] (with the input index) for a NaN or infinite point of the
/// bin; [`GeodesicError::ZeroNeighbours`] or [`GeodesicError::TooManyNeighbours`] unless
/// `0 < neighbours < indices.len()`.
pub fn bin_distances(
    points: &[[f64; 3]],
    indices: &[usize],
    params: &GeodesicParams,
) -> Result<Bin, GeodesicError> {
    let mut local = Vec::with_capacity(indices.len());
    for &index in indices {
        match points.get(index) {
            Some(&p) => local.push(p),
            None => {
                return Err(GeodesicError::IndexOutOfRange {
                    index,
                    points: points.len(),
                });
            }
        }
    }
    check_finite(&local, |position| indices[position])?;
    let graph = knn_graph(&local, params.neighbours)?;
    let (graph, bridges) = connect_components(&local, graph);
    Ok(Bin {
        indices: indices.to_vec(),
        distances: all_pairs(&graph, params.threads),
        bridges,
    })
}

/// Approximate geodesic matrices of `points` over random bins (the paper's `P` matrices of
/// `N' x N'`): [`split_bins`] with `seed`, then [`bin_distances`] for each bin.
///
/// The same points, parameters and seed give the same bins and distances, whatever
/// `params.threads`. See the [module documentation](self) for the partial bin and the bridges.
///
/// # Errors
///
/// [`GeodesicError::ZeroBinSize`]; [`GeodesicError::TooFewPoints`] when `points` cannot fill one
/// bin; [`GeodesicError::NonFinitePoint`]; [`GeodesicError::ZeroNeighbours`] or
/// [`GeodesicError::TooManyNeighbours`] unless `neighbours` is below every bin's size. All are
/// checked before any distance is computed.
pub fn bin_geodesics(
    points: &[[f64; 3]],
    params: &GeodesicParams,
    seed: u64,
) -> Result<Vec<Bin>, GeodesicError> {
    if params.bin_size == 0 {
        return Err(GeodesicError::ZeroBinSize);
    }
    if points.len() < params.bin_size {
        return Err(GeodesicError::TooFewPoints {
            points: points.len(),
            bin_size: params.bin_size,
        });
    }
    check_finite(points, |i| i)?;
    let bins = split_bins(points.len(), params.bin_size, seed);
    let smallest = bins.iter().map(Vec::len).min().unwrap_or(params.bin_size);
    check_neighbours(params.neighbours, smallest)?;
    bins.iter()
        .map(|indices| bin_distances(points, indices, params))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(n: usize, step: f64) -> Vec<[f64; 3]> {
        (0..n).map(|i| [i as f64 * step, 0.0, 0.0]).collect()
    }

    #[test]
    fn knn_graph_of_a_line_joins_neighbours() {
        let points = line(5, 1.0);
        let graph = knn_graph(&points, 2).unwrap();
        assert_eq!(graph.len(), 5);
        let n0: Vec<_> = graph.neighbours(0).collect();
        assert_eq!(n0, vec![(1, 1.0), (2, 2.0)]);
        // 4's two nearest are 3 and 2; 2 has 0 because 0 chose it (symmetric graph).
        let n2: Vec<usize> = graph.neighbours(2).map(|(j, _)| j).collect();
        assert_eq!(n2, vec![0, 1, 3, 4]);
        assert_eq!(graph.neighbours(9).count(), 0);
        assert_eq!(graph.component_count(), 1);
    }

    #[test]
    fn shortest_paths_on_a_line_are_exact() {
        let points = line(6, 0.5);
        let graph = knn_graph(&points, 1).unwrap();
        let mut out = vec![0.0; 6];
        shortest_paths(&graph, 5, &mut out);
        assert_eq!(out, vec![2.5, 2.0, 1.5, 1.0, 0.5, 0.0]);
        // Longer output: the rest is infinity; shorter: a prefix; bad source: all infinity.
        let mut long = vec![0.0; 8];
        shortest_paths(&graph, 0, &mut long);
        assert_eq!(&long[..6], &[0.0, 0.5, 1.0, 1.5, 2.0, 2.5]);
        assert!(long[6..].iter().all(|d| d.is_infinite()));
        let mut short = vec![0.0; 3];
        shortest_paths(&graph, 5, &mut short);
        assert_eq!(short, vec![2.5, 2.0, 1.5]);
        let mut none = vec![0.0; 6];
        shortest_paths(&graph, 6, &mut none);
        assert!(none.iter().all(|d| d.is_infinite()));
    }

    #[test]
    fn unreachable_vertices_are_infinite() {
        let mut points = line(3, 1.0);
        points.extend(line(3, 1.0).iter().map(|p| [p[0] + 100.0, 0.0, 0.0]));
        let graph = knn_graph(&points, 1).unwrap();
        assert_eq!(graph.component_count(), 2);
        let mut out = vec![0.0; 6];
        shortest_paths(&graph, 0, &mut out);
        assert_eq!(&out[..3], &[0.0, 1.0, 2.0]);
        assert!(out[3..].iter().all(|d| d.is_infinite()));
    }

    #[test]
    fn bridges_are_the_shortest_edges_between_components() {
        // Three clusters on a line: [0,1,2], [10,11,12], [30,31,32].
        let mut points = Vec::new();
        for base in [0.0, 10.0, 30.0] {
            points.extend(line(3, 1.0).iter().map(|p| [p[0] + base, 0.0, 0.0]));
        }
        let graph = knn_graph(&points, 1).unwrap();
        assert_eq!(graph.component_count(), 3);
        let (joined, bridges) = connect_components(&points, graph);
        assert_eq!(bridges, 2);
        assert_eq!(joined.component_count(), 1);
        // 2-3 (x 2 -> 10) and 5-6 (x 12 -> 30), not the longer 2-6.
        assert!(joined.neighbours(2).any(|(j, w)| j == 3 && w == 8.0));
        assert!(joined.neighbours(5).any(|(j, w)| j == 6 && w == 18.0));
        assert_eq!(joined.edge_count(), 2 * 3 + 2);
    }

    #[test]
    fn all_pairs_is_symmetric_with_zero_diagonal() {
        let points: Vec<[f64; 3]> = (0..40)
            .map(|i| {
                let t = f64::from(i) * 0.3;
                [t.cos(), t.sin(), 0.1 * t]
            })
            .collect();
        let graph = knn_graph(&points, 3).unwrap();
        for threads in [1, 2, 5] {
            let m = all_pairs(&graph, threads);
            for i in 0..40 {
                assert_eq!(m[i * 40 + i], 0.0);
                for j in 0..40 {
                    assert_eq!(m[i * 40 + j], m[j * 40 + i]);
                }
            }
        }
    }

    #[test]
    fn split_bins_keeps_a_half_bin_and_drops_less() {
        let bins = split_bins(25, 10, 1);
        assert_eq!(
            bins.iter().map(Vec::len).collect::<Vec<_>>(),
            vec![10, 10, 5]
        );
        let mut all: Vec<usize> = bins.concat();
        all.sort_unstable();
        assert_eq!(all, (0..25).collect::<Vec<_>>());
        let bins = split_bins(24, 10, 1);
        assert_eq!(bins.iter().map(Vec::len).collect::<Vec<_>>(), vec![10, 10]);
        assert!(split_bins(24, 0, 1).is_empty());
        // Odd bin size: half rounds up.
        assert_eq!(split_bins(7 + 3, 7, 1).len(), 1);
        assert_eq!(split_bins(7 + 4, 7, 1).len(), 2);
    }

    #[test]
    fn params_from_config() {
        let params = GeodesicParams::from(&tactile_config::GeodesicSection::default());
        assert_eq!(params, GeodesicParams::default());
    }
}
