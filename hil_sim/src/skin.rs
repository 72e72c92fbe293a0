//! Skin geometry: the outer surface as a dense point cloud, the 19 sensing sites under it, the
//! projection onto the surface, and skin coordinates for placing a contact.
//!
//! All positions are in the finger frame (metres): `+x` toward the fingertip, the sensing pad on
//! the `-z` side, `y` lateral (the BioTac frame of `data/biotac_electrodes.txt`). Three skins share
//! one interface, so nothing downstream changes but the geometry:
//!
//! - **BioTac**: rigid core of radius 5.08 mm (cylinder along `x` for `x <= 0`, hemisphere for
//!   `x > 0`), skin [`SKIN_THICKNESS`] thick over it, so the outer surface has radius 7.08 mm;
//!   the 19 electrodes at their published positions and normals; the nail covers the `z > 0` half.
//! - **dome**: a hemisphere of outer radius 12 mm, apex at `-z` (TacTip-like), 19 sites on a
//!   Fibonacci spiral over the core cap.
//! - **pad**: a flat 24 x 18 mm rectangle facing `-z`, 19 sites on a hexagon of two rings.
//!
//! Skin coordinates `(u, v)` name a contact location: on the BioTac and the dome `u` is the arc
//! length along the finger axis (m, `u > 0` toward the tip) and `v` the roll angle about the
//! finger axis from the pad's centre line (rad); on the pad `u` is the position along `x` (m) and
//! `v` the finger's yaw about the pad normal (rad), since a flat pad touches a cylinder along a
//! line whose position along `x` and angle are all there is to know.
//!
//! # Size
//!
//! Over 800 lines, as one idea: the skin of each built-in shape (BioTac, dome, pad: surface points,
//! sites, skin coordinates) is data beside the code that projects and locates on it; the shapes
//! share every function, so a file per shape would repeat them.

use std::f64::consts::{FRAC_PI_2, PI};

use kiddo::{KdTree, SquaredEuclidean};
use nalgebra::Vector3;
use tactile_config::SkinGeometry;

/// Number of sensing sites of every skin.
pub const N_SITES: usize = 19;
/// Thickness of the skin (and fluid) layer over the rigid core (m).
pub const SKIN_THICKNESS: f64 = 0.002;
/// Spacing of the surface point cloud (m).
pub const SPACING: f64 = 0.0005;

/// BioTac core radius (m), from the electrode table (electrodes sit 5.08 mm from the axis).
pub const BIOTAC_CORE_RADIUS: f64 = 0.00508;
/// BioTac outer skin radius (m).
pub const BIOTAC_RADIUS: f64 = BIOTAC_CORE_RADIUS + SKIN_THICKNESS;
/// Where the BioTac's skin ends behind the finger origin (m); the skin is about 28 mm long.
pub const BIOTAC_BACK: f64 = -0.021;
/// Dome outer radius (m).
pub const DOME_RADIUS: f64 = 0.012;
/// Largest polar angle of the dome's skin from its apex (rad); beyond it is the rigid mount.
pub const DOME_MAX_POLAR: f64 = 85.0 * PI / 180.0;
/// Pad half-length along `x` and half-width along `y` (m).
pub const PAD_HALF: [f64; 2] = [0.012, 0.009];
/// Depth of the pad's outer surface below the finger origin (m).
pub const PAD_DEPTH: f64 = 0.004;

/// The published BioTac electrode table (copied from `../shared/data/`, sources in its header).
pub const BIOTAC_ELECTRODES_TXT: &str = include_str!("../data/biotac_electrodes.txt");

/// A sensing site (electrode) on the core, under the skin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Site {
    /// Position (m).
    pub position: Vector3<f64>,
    /// Outward unit normal.
    pub normal: Vector3<f64>,
}

/// One patch of the outer skin surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfacePoint {
    /// Position (m).
    pub position: Vector3<f64>,
    /// Outward unit normal.
    pub normal: Vector3<f64>,
    /// Area this point stands for (m^2).
    pub area: f64,
    /// On the nail (rigid, no fluid to thin): presses on no electrode.
    pub nail: bool,
}

/// Where to put a contact: the skin point, its outward normal and the yaw about that normal
/// (zero but on a flat skin) — a sensor file's [`tactile_sensor::Place`], one definition.
pub type Placement = tactile_sensor::Place;

/// A skin location outside what the geometry has.
#[derive(Debug, Clone, PartialEq)]
pub struct LocationError {
    /// Which coordinate.
    pub name: &'static str,
    /// Its value.
    pub value: f64,
    /// Smallest allowed.
    pub min: f64,
    /// Largest allowed.
    pub max: f64,
    /// Geometry name.
    pub geometry: String,
    /// A sensor file's skin: why the place is not on it (the whole explanation).
    pub detail: Option<String>,
}

impl std::fmt::Display for LocationError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.detail {
            Some(d) => write!(f, "{d}"),
            None => write!(
                f,
                "skin location {} = {} is outside the {} skin ({} ..= {}); see \
                 hil_sim/README.md for the skin coordinates of each geometry",
                self.name, self.value, self.geometry, self.min, self.max
            ),
        }
    }
}

impl std::error::Error for LocationError {}

/// A run of surface points close together, with a sphere holding them all: the contact
/// computation skips whole clusters far from the handle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cluster {
    /// First point index.
    pub start: u32,
    /// One past the last point index.
    pub end: u32,
    /// Centre of the bounding sphere.
    pub center: Vector3<f64>,
    /// Its radius.
    pub radius: f64,
}

/// Edge of the cubes the points are grouped by into clusters (m).
const CLUSTER_CELL: f64 = 0.003;

/// What a skin's shape is: one of the built-in analytic ones, or a sensor description file's
/// mesh.
#[derive(Debug, Clone)]
enum Shape {
    Analytic(SkinGeometry),
    File(Box<FileShape>),
}

/// A skin from a sensor file: the description and, per surface point, the mesh face it lies on,
/// with a k-d tree of the points for the projection.
#[derive(Debug, Clone)]
struct FileShape {
    sensor: tactile_sensor::Sensor,
    faces: Vec<u32>,
    tree: kiddo::ImmutableKdTree<f64, 3>,
    ranges: crate::demo::Ranges,
}

/// A skin: surface points with their neighbours, sensing sites, and its shape.
#[derive(Debug, Clone)]
pub struct Skin {
    shape: Shape,
    name: String,
    points: Vec<SurfacePoint>,
    /// Compressed neighbour lists: neighbours of point `i` are `adj[adj_start[i]..adj_start[i+1]]`.
    adj_start: Vec<u32>,
    adj: Vec<u32>,
    sites: [Site; N_SITES],
    clusters: Vec<Cluster>,
    bound_center: Vector3<f64>,
    bound_radius: f64,
}

impl Skin {
    /// Build a skin of `geometry`.
    pub fn new(geometry: SkinGeometry) -> Self {
        let (points, sites) = match geometry {
            SkinGeometry::Biotac => (biotac_points(), biotac_sites()),
            SkinGeometry::Dome => (dome_points(), dome_sites()),
            SkinGeometry::Pad => (pad_points(), pad_sites()),
        };
        Self::build(
            |_, _| Shape::Analytic(geometry),
            geometry_name(geometry).to_owned(),
            points,
            sites,
        )
    }

    /// The skin a simulator configuration asks for: `skin.sensor`'s file if it names one,
    /// else the built-in `skin.geometry`.
    ///
    /// # Errors
    ///
    /// The sensor file's error (file, line, key), or its missing `[demonstrations]`.
    pub fn from_config(cfg: &tactile_config::SimConfig) -> Result<Self, String> {
        match &cfg.skin.sensor {
            None => Ok(Self::new(cfg.skin.geometry)),
            Some(path) => {
                let sensor = tactile_sensor::Sensor::load(path).map_err(|e| e.to_string())?;
                Self::from_sensor(sensor)
            }
        }
    }

    /// The demonstrations the demonstrator makes on this skin.
    pub fn ranges(&self) -> crate::demo::Ranges {
        match &self.shape {
            Shape::Analytic(g) => crate::demo::ranges(*g),
            Shape::File(f) => f.ranges,
        }
    }

    /// Whether the skin is flat (its rotation targets turn the finger about the skin's
    /// normal, so that the contact point stays where it is).
    pub fn is_planar(&self) -> bool {
        match &self.shape {
            Shape::Analytic(g) => *g == SkinGeometry::Pad,
            Shape::File(f) => f.sensor.coordinates.chart == tactile_sensor::Chart::Planar,
        }
    }

    /// The sensor description the skin was built from (none for a built-in skin).
    pub fn sensor(&self) -> Option<&tactile_sensor::Sensor> {
        match &self.shape {
            Shape::Analytic(_) => None,
            Shape::File(f) => Some(&f.sensor),
        }
    }

    /// The skin a sensor description file describes (`sensors/README.md`): its surface sampled
    /// from the mesh, its electrodes as the sites, its coordinates for placements and the
    /// demonstrations of its `[demonstrations]`.
    ///
    /// # Errors
    ///
    /// A file without `[demonstrations]` (the demonstrator needs them).
    pub fn from_sensor(sensor: tactile_sensor::Sensor) -> Result<Self, String> {
        let Some(d) = sensor.demonstrations else {
            return Err(format!(
                "{}: the simulator needs a [demonstrations] section (what its demonstrator \
                 sweeps, sensors/README.md)",
                sensor.path.display()
            ));
        };
        let ranges = d;
        let (points, faces): (Vec<SurfacePoint>, Vec<u32>) = sensor
            .surface()
            .into_iter()
            .map(|(p, nail)| {
                (
                    SurfacePoint {
                        position: p.position,
                        normal: p.normal,
                        area: p.area,
                        nail,
                    },
                    p.face,
                )
            })
            .unzip();
        let sites = sensor.electrodes.map(|e| Site {
            position: e.position,
            normal: e.normal,
        });
        let name = sensor.name.clone();
        // The tree over the points in their final order, and each one's face.
        let shape = move |sorted: &[SurfacePoint], order: &[usize]| {
            let coords: Vec<[f64; 3]> = sorted.iter().map(|p| p.position.into()).collect();
            Shape::File(Box::new(FileShape {
                sensor,
                faces: order.iter().map(|&i| faces[i]).collect(),
                tree: kiddo::ImmutableKdTree::new_from_slice(&coords),
                ranges,
            }))
        };
        Ok(Self::build(shape, name, points, sites))
    }

    /// The skin of `points` (grouped into clusters here) and `sites`, its shape made by
    /// `shape` from the points in their final order and, for each, its index in `points`.
    fn build(
        shape: impl FnOnce(&[SurfacePoint], &[usize]) -> Shape,
        name: String,
        points: Vec<SurfacePoint>,
        sites: [Site; N_SITES],
    ) -> Self {
        let cell = |p: &SurfacePoint| {
            let c = p.position / CLUSTER_CELL;
            (c.x.floor() as i64, c.y.floor() as i64, c.z.floor() as i64)
        };
        let mut order: Vec<usize> = (0..points.len()).collect();
        order.sort_by_key(|&i| cell(&points[i]));
        let points: Vec<SurfacePoint> = order.iter().map(|&i| points[i]).collect();
        let shape = shape(&points, &order);
        let mut clusters = Vec::new();
        let mut start = 0;
        while start < points.len() {
            let key = cell(&points[start]);
            let mut end = start + 1;
            while end < points.len() && cell(&points[end]) == key {
                end += 1;
            }
            let run = &points[start..end];
            let center = run.iter().map(|p| p.position).sum::<Vector3<f64>>() / run.len() as f64;
            let radius = run
                .iter()
                .map(|p| (p.position - center).norm())
                .fold(0.0, f64::max);
            clusters.push(Cluster {
                start: start as u32,
                end: end as u32,
                center,
                radius,
            });
            start = end;
        }
        let (adj_start, adj) = neighbours(&points, 1.8 * SPACING);
        let n = points.len() as f64;
        let bound_center = points.iter().map(|p| p.position).sum::<Vector3<f64>>() / n;
        let bound_radius = points
            .iter()
            .map(|p| (p.position - bound_center).norm())
            .fold(0.0, f64::max);
        Self {
            shape,
            name,
            points,
            adj_start,
            adj,
            sites,
            clusters,
            bound_center,
            bound_radius,
        }
    }

    /// The clusters of nearby points, covering every point once.
    pub fn clusters(&self) -> &[Cluster] {
        &self.clusters
    }

    /// Lower-case name of the geometry (a sensor file's `name`).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The surface point cloud.
    pub fn points(&self) -> &[SurfacePoint] {
        &self.points
    }

    /// The neighbours of point `i` on the surface (within 1.8 point spacings).
    pub fn neighbours(&self, i: usize) -> &[u32] {
        let a = self.adj_start[i] as usize;
        let b = self.adj_start[i + 1] as usize;
        &self.adj[a..b]
    }

    /// The 19 sensing sites.
    pub fn sites(&self) -> &[Site; N_SITES] {
        &self.sites
    }

    /// A sphere holding every surface point: `(centre, radius)`.
    pub fn bounding_sphere(&self) -> (Vector3<f64>, f64) {
        (self.bound_center, self.bound_radius)
    }

    /// The deepest penetration of the outer skin into `handle` (a cylinder given in the finger
    /// frame by a point `c`, a unit axis `u` and radius `r`), from the analytic shape where there
    /// is one (capsule, sphere) and from the point cloud for the pad; negative when apart.
    pub fn max_penetration(&self, c: &Vector3<f64>, u: &Vector3<f64>, r: f64) -> f64 {
        let geometry = match &self.shape {
            Shape::Analytic(g) => *g,
            // A file's skin: from the point cloud, as the pad's.
            Shape::File(_) => SkinGeometry::Pad,
        };
        match geometry {
            SkinGeometry::Biotac => {
                // The outer skin is the capsule of radius BIOTAC_RADIUS around the segment
                // from (BIOTAC_BACK, 0, 0) to the origin (the back end is not a hemisphere, but
                // the handle never reaches behind the skin in practice).
                let d = line_segment_distance(
                    c,
                    u,
                    &Vector3::new(BIOTAC_BACK, 0.0, 0.0),
                    &Vector3::zeros(),
                );
                r + BIOTAC_RADIUS - d
            }
            SkinGeometry::Dome => {
                let w = -c;
                let along = w.dot(u);
                let d = (w.norm_squared() - along * along).max(0.0).sqrt();
                r + DOME_RADIUS - d
            }
            SkinGeometry::Pad => self.cloud_penetration(c, u, r),
        }
    }

    /// [`Skin::max_penetration`] from the point cloud: the largest `r - distance` of a point to
    /// the axis, cluster by cluster, skipping each cluster whose bounding sphere cannot beat
    /// the best so far (the maximum is the same, exactly, as over every point).
    fn cloud_penetration(&self, c: &Vector3<f64>, u: &Vector3<f64>, r: f64) -> f64 {
        let off_axis = |q: &Vector3<f64>| {
            let w = q - c;
            let along = w.dot(u);
            (w.norm_squared() - along * along).max(0.0).sqrt()
        };
        let mut best = f64::MIN;
        for cl in &self.clusters {
            if r - (off_axis(&cl.center) - cl.radius) < best {
                continue;
            }
            for p in &self.points[cl.start as usize..cl.end as usize] {
                best = best.max(r - off_axis(&p.position));
            }
        }
        best
    }

    /// Total skin area (m^2).
    pub fn area(&self) -> f64 {
        self.points.iter().map(|p| p.area).sum()
    }

    /// The closest point of the outer surface to `p`, with the outward normal there.
    pub fn project(&self, p: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        let geometry = match &self.shape {
            Shape::Analytic(g) => *g,
            Shape::File(f) => return f.project(p),
        };
        match geometry {
            SkinGeometry::Biotac => {
                if p.x > 0.0 {
                    let n = unit_or(p, Vector3::x());
                    (n * BIOTAC_RADIUS, n)
                } else {
                    let n = unit_or(&Vector3::new(0.0, p.y, p.z), -Vector3::z());
                    let x = p.x.max(BIOTAC_BACK);
                    (Vector3::new(x, 0.0, 0.0) + n * BIOTAC_RADIUS, n)
                }
            }
            SkinGeometry::Dome => {
                let mut n = unit_or(p, -Vector3::z());
                // Above the skin's rim: the nearest skin is the rim.
                let rim_z = -DOME_MAX_POLAR.cos();
                if n.z > rim_z {
                    let lateral = Vector3::new(n.x, n.y, 0.0);
                    let l = unit_or(&lateral, Vector3::x());
                    n = l * DOME_MAX_POLAR.sin() + Vector3::new(0.0, 0.0, rim_z);
                }
                (n * DOME_RADIUS, n)
            }
            SkinGeometry::Pad => (
                Vector3::new(
                    p.x.clamp(-PAD_HALF[0], PAD_HALF[0]),
                    p.y.clamp(-PAD_HALF[1], PAD_HALF[1]),
                    -PAD_DEPTH,
                ),
                -Vector3::z(),
            ),
        }
    }

    /// The valid ranges of the skin coordinates: `([u_min, u_max], [v_min, v_max])`.
    pub fn location_range(&self) -> ([f64; 2], [f64; 2]) {
        let geometry = match &self.shape {
            Shape::Analytic(g) => *g,
            Shape::File(f) => return (f.sensor.coordinates.u, f.sensor.coordinates.v),
        };
        match geometry {
            SkinGeometry::Biotac => ([BIOTAC_BACK + 0.002, BIOTAC_RADIUS * 1.4], [-PI, PI]),
            SkinGeometry::Dome => {
                let m = DOME_RADIUS * 1.2;
                ([-m, m], [-1.2, 1.2])
            }
            SkinGeometry::Pad => ([-PAD_HALF[0] + 0.002, PAD_HALF[0] - 0.002], [-0.8, 0.8]),
        }
    }

    /// The skin coordinates `(u, v)` of skin point `p` (the inverse of [`Skin::location`]'s
    /// point); `None` on a planar skin (whose `v` is a yaw, which a point does not tell) or where
    /// `p` has none.
    pub fn coordinates_of(&self, p: &Vector3<f64>) -> Option<[f64; 2]> {
        let geometry = match &self.shape {
            Shape::Analytic(g) => *g,
            Shape::File(f) => {
                return f
                    .sensor
                    .coordinates_of(p)
                    .and_then(|(u, v)| v.map(|v| [u, v]));
            }
        };
        let v = p.y.atan2(-p.z);
        let ring = p.y.hypot(p.z);
        match geometry {
            SkinGeometry::Biotac if p.x <= 0.0 => Some([p.x, v]),
            SkinGeometry::Biotac => Some([BIOTAC_RADIUS * p.x.atan2(ring), v]),
            SkinGeometry::Dome => Some([DOME_RADIUS * p.x.atan2(ring), v]),
            SkinGeometry::Pad => None,
        }
    }

    /// The placement for skin coordinates `(u, v)` (see the module docs).
    pub fn location(&self, u: f64, v: f64) -> Result<Placement, LocationError> {
        let (ur, vr) = self.location_range();
        let check = |name, value: f64, r: [f64; 2]| {
            if value.is_finite() && value >= r[0] && value <= r[1] {
                Ok(())
            } else {
                Err(LocationError {
                    name,
                    value,
                    min: r[0],
                    max: r[1],
                    geometry: self.name.clone(),
                    detail: None,
                })
            }
        };
        check("u", u, ur)?;
        check("v", v, vr)?;
        let geometry = match &self.shape {
            Shape::Analytic(g) => *g,
            Shape::File(f) => {
                return f.sensor.place(u, v).map_err(|e| LocationError {
                    name: "(u, v)",
                    value: u,
                    min: ur[0],
                    max: ur[1],
                    geometry: self.name.clone(),
                    detail: Some(e.0),
                });
            }
        };
        Ok(match geometry {
            SkinGeometry::Biotac => {
                if u <= 0.0 {
                    let n = Vector3::new(0.0, v.sin(), -v.cos());
                    Placement {
                        point: Vector3::new(u, 0.0, 0.0) + n * BIOTAC_RADIUS,
                        normal: n,
                        yaw: 0.0,
                    }
                } else {
                    let t = (u / BIOTAC_RADIUS).min(FRAC_PI_2);
                    let n = Vector3::new(t.sin(), t.cos() * v.sin(), -t.cos() * v.cos());
                    Placement {
                        point: n * BIOTAC_RADIUS,
                        normal: n,
                        yaw: 0.0,
                    }
                }
            }
            SkinGeometry::Dome => {
                let t = u / DOME_RADIUS;
                let n = Vector3::new(t.sin(), t.cos() * v.sin(), -t.cos() * v.cos());
                if -n.z < DOME_MAX_POLAR.cos() {
                    return Err(LocationError {
                        name: "polar angle of (u, v)",
                        value: (-n.z).acos(),
                        min: 0.0,
                        max: DOME_MAX_POLAR,
                        geometry: self.name.clone(),
                        detail: None,
                    });
                }
                Placement {
                    point: n * DOME_RADIUS,
                    normal: n,
                    yaw: 0.0,
                }
            }
            SkinGeometry::Pad => Placement {
                point: Vector3::new(u, 0.0, -PAD_DEPTH),
                normal: -Vector3::z(),
                yaw: v,
            },
        })
    }

    /// The contact location as a BioTac user estimates it from electrode values: the centroid of
    /// the site positions weighted by the squared tared values, projected onto the outer skin.
    /// `None` when every tared value is zero.
    pub fn estimate_contact(&self, tared: &[f64; N_SITES]) -> Option<Vector3<f64>> {
        let mut sum = Vector3::zeros();
        let mut w_total = 0.0;
        for (site, t) in self.sites.iter().zip(tared) {
            let w = t * t;
            sum += site.position * w;
            w_total += w;
        }
        if w_total <= 0.0 || !w_total.is_finite() {
            return None;
        }
        Some(self.project(&(sum / w_total)).0)
    }
}

impl FileShape {
    /// The closest point of the skin's faces to `p`, with the smoothed normal there: exact
    /// over the faces of the 8 surface points nearest to `p`.
    fn project(&self, p: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        const CANDIDATES: std::num::NonZero<usize> = match std::num::NonZero::new(8) {
            Some(n) => n,
            None => std::num::NonZero::<usize>::MIN,
        };
        let mesh = &self.sensor.mesh;
        let mut best: Option<(f64, Vector3<f64>, usize)> = None;
        for nb in self
            .tree
            .nearest_n::<SquaredEuclidean>(&[p.x, p.y, p.z], CANDIDATES)
        {
            let Some(&face) = usize::try_from(nb.item)
                .ok()
                .and_then(|i| self.faces.get(i))
            else {
                continue;
            };
            let f = face as usize;
            let [a, b, c] = mesh.corners(f);
            let q = tactile_sensor::mesh::closest_on_triangle(p, &a, &b, &c);
            let d = (q - p).norm_squared();
            if best.is_none_or(|(bd, _, _)| d < bd) {
                best = Some((d, q, f));
            }
        }
        match best {
            Some((_, q, f)) => (q, mesh.normal_at(f, &q)),
            None => (*p, -Vector3::z()),
        }
    }
}

pub use tactile_sensor::header::{
    ELECTRODES as HEADER_ELECTRODES, GEOMETRY as HEADER_GEOMETRY, MAX_POINTS as MAX_HEADER_POINTS,
    POINTS as HEADER_POINTS, RESOLUTION as HEADER_RESOLUTION,
};

/// The recording header entries that describe the sensor's geometry, for a reader that has no
/// simulator (the trainer estimates contact points from electrode values with them):
/// [`tactile_sensor::header::entries`] of this skin's name, sites and points.
pub fn header_entries(skin: &Skin) -> Vec<(String, String)> {
    if let Some(sensor) = skin.sensor() {
        // A sensor file's skin: its description and fingerprint too, so that `tactile-train
        // train --sensor FILE` can tell the file it was recorded with.
        return sensor.header_entries();
    }
    let sites: Vec<[f64; 3]> = skin.sites().iter().map(|s| s.position.into()).collect();
    let points: Vec<[f64; 3]> = skin.points().iter().map(|p| p.position.into()).collect();
    let coordinates: Option<Vec<Option<[f64; 2]>>> = (!skin.is_planar()).then(|| {
        skin.points()
            .iter()
            .map(|p| skin.coordinates_of(&p.position))
            .collect()
    });
    tactile_sensor::header::entries(skin.name(), &sites, &points, coordinates.as_deref())
}

/// Lower-case name of a geometry, as in the configuration.
pub fn geometry_name(g: SkinGeometry) -> &'static str {
    match g {
        SkinGeometry::Biotac => "biotac",
        SkinGeometry::Dome => "dome",
        SkinGeometry::Pad => "pad",
    }
}

/// Distance between the line through `c` along unit `u` and the segment `a`-`b`.
fn line_segment_distance(
    c: &Vector3<f64>,
    u: &Vector3<f64>,
    a: &Vector3<f64>,
    b: &Vector3<f64>,
) -> f64 {
    // Distance from a point on the segment to the line is convex in the segment parameter:
    // minimise it by golden-section search (exact enough, and no special cases).
    let dist = |s: f64| {
        let p = a + (b - a) * s;
        let w = p - c;
        let along = w.dot(u);
        (w.norm_squared() - along * along).max(0.0).sqrt()
    };
    let (mut lo, mut hi) = (0.0, 1.0);
    let g = 0.618_033_988_749_895;
    for _ in 0..60 {
        let m1 = hi - g * (hi - lo);
        let m2 = lo + g * (hi - lo);
        if dist(m1) < dist(m2) {
            hi = m2;
        } else {
            lo = m1;
        }
    }
    dist(0.5 * (lo + hi))
}

fn unit_or(v: &Vector3<f64>, fallback: Vector3<f64>) -> Vector3<f64> {
    let n = v.norm();
    if n > 1e-12 { v / n } else { fallback }
}

fn biotac_points() -> Vec<SurfacePoint> {
    let r = BIOTAC_RADIUS;
    let mut out = Vec::new();
    // Cylinder, x in (BIOTAC_BACK, 0].
    let nx = ((-BIOTAC_BACK) / SPACING).round() as usize;
    let dx = -BIOTAC_BACK / nx as f64;
    let nphi = (2.0 * PI * r / SPACING).round() as usize;
    let dphi = 2.0 * PI / nphi as f64;
    for i in 0..nx {
        let x = BIOTAC_BACK + (i as f64 + 0.5) * dx;
        for k in 0..nphi {
            let phi = (k as f64 + 0.5) * dphi - PI;
            let n = Vector3::new(0.0, phi.sin(), -phi.cos());
            out.push(SurfacePoint {
                position: Vector3::new(x, 0.0, 0.0) + n * r,
                normal: n,
                area: dx * r * dphi,
                nail: n.z > 0.0,
            });
        }
    }
    // Hemispherical tip, rings of polar angle t from the equator (x = 0) to the tip.
    let nt = (FRAC_PI_2 * r / SPACING).round() as usize;
    let dt = FRAC_PI_2 / nt as f64;
    for k in 0..nt {
        let t = (k as f64 + 0.5) * dt;
        let ring = (2.0 * PI * r * t.cos() / SPACING).round().max(1.0) as usize;
        let dphi = 2.0 * PI / ring as f64;
        for m in 0..ring {
            let phi = (m as f64 + 0.5) * dphi - PI;
            let n = Vector3::new(t.sin(), t.cos() * phi.sin(), -t.cos() * phi.cos());
            out.push(SurfacePoint {
                position: n * r,
                normal: n,
                area: r * r * dt * t.cos() * dphi,
                nail: n.z > 0.0,
            });
        }
    }
    out
}

fn dome_points() -> Vec<SurfacePoint> {
    let r = DOME_RADIUS;
    let mut out = Vec::new();
    let nt = (DOME_MAX_POLAR * r / SPACING).round() as usize;
    let dt = DOME_MAX_POLAR / nt as f64;
    for k in 0..nt {
        let t = (k as f64 + 0.5) * dt;
        let ring = (2.0 * PI * r * t.sin() / SPACING).round().max(1.0) as usize;
        let dphi = 2.0 * PI / ring as f64;
        for m in 0..ring {
            let phi = (m as f64 + 0.5) * dphi;
            let n = Vector3::new(t.sin() * phi.cos(), t.sin() * phi.sin(), -t.cos());
            out.push(SurfacePoint {
                position: n * r,
                normal: n,
                area: r * r * dt * t.sin() * dphi,
                nail: false,
            });
        }
    }
    out
}

fn pad_points() -> Vec<SurfacePoint> {
    let mut out = Vec::new();
    let nx = (2.0 * PAD_HALF[0] / SPACING).round() as usize;
    let ny = (2.0 * PAD_HALF[1] / SPACING).round() as usize;
    let dx = 2.0 * PAD_HALF[0] / nx as f64;
    let dy = 2.0 * PAD_HALF[1] / ny as f64;
    for i in 0..nx {
        for j in 0..ny {
            out.push(SurfacePoint {
                position: Vector3::new(
                    -PAD_HALF[0] + (i as f64 + 0.5) * dx,
                    -PAD_HALF[1] + (j as f64 + 0.5) * dy,
                    -PAD_DEPTH,
                ),
                normal: -Vector3::z(),
                area: dx * dy,
                nail: false,
            });
        }
    }
    out
}

/// Parse the published electrode table: 19 rows `idx x y z nx ny nz` (mm), `#` comments.
pub fn parse_electrode_table(text: &str) -> Result<[Site; N_SITES], String> {
    let mut sites = [Site {
        position: Vector3::zeros(),
        normal: -Vector3::z(),
    }; N_SITES];
    let mut seen = [false; N_SITES];
    for (line_no, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<f64> = line
            .split_whitespace()
            .map(|f| f.parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| format!("line {}: {e}: {line:?}", line_no + 1))?;
        if fields.len() != 7 {
            return Err(format!(
                "line {}: expected 7 numbers (idx x y z nx ny nz), found {}",
                line_no + 1,
                fields.len()
            ));
        }
        let idx = fields[0] as usize;
        if !(1..=N_SITES).contains(&idx) || seen[idx - 1] {
            return Err(format!("line {}: bad or repeated index {idx}", line_no + 1));
        }
        seen[idx - 1] = true;
        let n = Vector3::new(fields[4], fields[5], fields[6]);
        sites[idx - 1] = Site {
            position: Vector3::new(fields[1], fields[2], fields[3]) * 1e-3,
            normal: n / n.norm(),
        };
    }
    if let Some(missing) = seen.iter().position(|s| !s) {
        return Err(format!("electrode {} is missing", missing + 1));
    }
    Ok(sites)
}

fn biotac_sites() -> [Site; N_SITES] {
    // The table is part of the source (include_str!) and checked by a test; a failure here is a
    // build defect, never input.
    parse_electrode_table(BIOTAC_ELECTRODES_TXT).unwrap_or_else(|_| {
        [Site {
            position: Vector3::zeros(),
            normal: -Vector3::z(),
        }; N_SITES]
    })
}

fn dome_sites() -> [Site; N_SITES] {
    // A Fibonacci spiral over the core cap (polar angle up to 65 deg from the apex): even cover.
    let core = DOME_RADIUS - SKIN_THICKNESS;
    let max = 65.0_f64.to_radians();
    let golden = PI * (3.0 - 5.0_f64.sqrt());
    let mut out = [Site {
        position: Vector3::zeros(),
        normal: -Vector3::z(),
    }; N_SITES];
    for (i, s) in out.iter_mut().enumerate() {
        let c = 1.0 - (i as f64 + 0.5) / N_SITES as f64 * (1.0 - max.cos());
        let t = c.acos();
        let phi = i as f64 * golden;
        let n = Vector3::new(t.sin() * phi.cos(), t.sin() * phi.sin(), -t.cos());
        *s = Site {
            position: n * core,
            normal: n,
        };
    }
    out
}

fn pad_sites() -> [Site; N_SITES] {
    // A hexagon of two rings around the centre (1 + 6 + 12 = 19), 4.5 mm apart, under the skin.
    let a = 0.0045;
    let z = -(PAD_DEPTH - SKIN_THICKNESS);
    let mut pos = vec![(0.0, 0.0)];
    for k in 0..6 {
        let t = k as f64 * PI / 3.0;
        pos.push((a * t.cos(), a * t.sin()));
    }
    for k in 0..6 {
        let t = k as f64 * PI / 3.0;
        pos.push((2.0 * a * t.cos(), 2.0 * a * t.sin()));
        let t2 = t + PI / 6.0;
        let r2 = a * 3.0_f64.sqrt();
        pos.push((r2 * t2.cos(), r2 * t2.sin()));
    }
    let mut out = [Site {
        position: Vector3::zeros(),
        normal: -Vector3::z(),
    }; N_SITES];
    for (s, (x, y)) in out.iter_mut().zip(pos) {
        s.position = Vector3::new(x, y, z);
    }
    out
}

/// Neighbour lists within `radius`, found with a k-d tree.
fn neighbours(points: &[SurfacePoint], radius: f64) -> (Vec<u32>, Vec<u32>) {
    let mut tree: KdTree<f64, 3> = KdTree::with_capacity(points.len());
    for (i, p) in points.iter().enumerate() {
        tree.add(&[p.position.x, p.position.y, p.position.z], i as u64);
    }
    let mut start = Vec::with_capacity(points.len() + 1);
    let mut adj = Vec::new();
    start.push(0u32);
    for (i, p) in points.iter().enumerate() {
        let q = [p.position.x, p.position.y, p.position.z];
        for nb in tree.within_unsorted::<SquaredEuclidean>(&q, radius * radius) {
            if nb.item as usize != i {
                adj.push(nb.item as u32);
            }
        }
        start.push(adj.len() as u32);
    }
    (start, adj)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn electrode_table_parses_and_lies_on_the_core() {
        let sites = parse_electrode_table(BIOTAC_ELECTRODES_TXT).expect("table");
        for (i, s) in sites.iter().enumerate() {
            assert!((s.normal.norm() - 1.0).abs() < 1e-9);
            assert!(s.position.z < 0.0, "electrode {} on the pad side", i + 1);
            // Cylinder electrodes are 5.08 mm from the axis.
            if s.position.x < 0.0 {
                let r = (s.position.y.powi(2) + s.position.z.powi(2)).sqrt();
                assert!(
                    (r - BIOTAC_CORE_RADIUS).abs() < 1e-4,
                    "electrode {}: r {r}",
                    i + 1
                );
            }
        }
        // Electrode 1 and 11 mirror each other in y.
        assert!((sites[0].position.y + sites[10].position.y).abs() < 1e-12);
        assert!(parse_electrode_table("1 0 0 0 0 0 1\n").is_err());
        assert!(parse_electrode_table("x y\n").is_err());
    }

    #[test]
    fn point_clouds_cover_the_surface() {
        for g in [SkinGeometry::Biotac, SkinGeometry::Dome, SkinGeometry::Pad] {
            let skin = Skin::new(g);
            let expected = match g {
                SkinGeometry::Biotac => {
                    2.0 * PI * BIOTAC_RADIUS * (-BIOTAC_BACK) + 2.0 * PI * BIOTAC_RADIUS.powi(2)
                }
                SkinGeometry::Dome => 2.0 * PI * DOME_RADIUS.powi(2) * (1.0 - DOME_MAX_POLAR.cos()),
                SkinGeometry::Pad => 4.0 * PAD_HALF[0] * PAD_HALF[1],
            };
            let rel = (skin.area() - expected).abs() / expected;
            assert!(rel < 0.01, "{g:?}: area {} vs {expected}", skin.area());
            // The clusters cover every point once and hold their points.
            let mut covered = 0;
            for c in skin.clusters() {
                for p in &skin.points()[c.start as usize..c.end as usize] {
                    assert!((p.position - c.center).norm() <= c.radius + 1e-12);
                }
                covered += (c.end - c.start) as usize;
            }
            assert_eq!(covered, skin.points().len());
            // Every point has neighbours, and projects onto itself.
            for (i, p) in skin.points().iter().enumerate() {
                assert!(!skin.neighbours(i).is_empty(), "{g:?}: point {i} alone");
                let (q, n) = skin.project(&p.position);
                assert!((q - p.position).norm() < 1e-9, "{g:?} point {i}");
                assert!((n - p.normal).norm() < 1e-9);
            }
        }
    }

    #[test]
    fn locations_lie_on_the_surface_and_refuse_the_outside() {
        for g in [SkinGeometry::Biotac, SkinGeometry::Dome, SkinGeometry::Pad] {
            let skin = Skin::new(g);
            let (ur, vr) = skin.location_range();
            for i in 0..=10 {
                for j in 0..=10 {
                    let u = ur[0] + (ur[1] - ur[0]) * i as f64 / 10.0;
                    let v = vr[0] + (vr[1] - vr[0]) * j as f64 / 10.0;
                    let Ok(pl) = skin.location(u, v) else {
                        continue;
                    };
                    let (q, n) = skin.project(&pl.point);
                    assert!((q - pl.point).norm() < 1e-9, "{g:?} ({u}, {v})");
                    assert!((n - pl.normal).norm() < 1e-9);
                }
            }
            assert!(skin.location(ur[1] + 0.01, 0.0).is_err());
            assert!(skin.location(0.0, f64::NAN).is_err());
            let e = skin.location(1.0, 0.0).unwrap_err().to_string();
            assert!(e.contains("outside") && e.contains(skin.name()), "{e}");
        }
    }

    #[test]
    fn coordinates_of_a_placement_are_its_coordinates() {
        for g in [SkinGeometry::Biotac, SkinGeometry::Dome] {
            let skin = Skin::new(g);
            let r = skin.ranges();
            for (u, v) in [
                (r.rotation_u[0], r.rotation_v[0]),
                (r.rotation_u[1], r.rotation_v[1]),
                (r.translation_u[0], 0.0),
                (r.translation_u[1], r.translation_v[1]),
            ] {
                let p = skin.location(u, v).expect("inside").point;
                let [cu, cv] = skin.coordinates_of(&p).expect("has coordinates");
                assert!(
                    (cu - u).abs() < 1e-9 && (cv - v).abs() < 1e-9,
                    "{g:?} {u} {v}"
                );
            }
            let entries: std::collections::BTreeMap<String, String> =
                header_entries(&skin).into_iter().collect();
            let uv: Vec<Option<[f64; 2]>> =
                serde_json::from_str(&entries[tactile_sensor::header::COORDINATES]).expect("JSON");
            assert_eq!(uv.len(), skin.points().len(), "{g:?}");
        }
        let pad = Skin::new(SkinGeometry::Pad);
        assert!(
            !header_entries(&pad)
                .iter()
                .any(|(k, _)| k == tactile_sensor::header::COORDINATES)
        );
    }

    #[test]
    fn header_entries_carry_the_sites_and_the_surface() {
        for g in [SkinGeometry::Biotac, SkinGeometry::Dome, SkinGeometry::Pad] {
            let skin = Skin::new(g);
            let entries: std::collections::BTreeMap<String, String> =
                header_entries(&skin).into_iter().collect();
            assert_eq!(
                entries.get(HEADER_GEOMETRY).map(String::as_str),
                Some(skin.name())
            );
            let sites: Vec<[f64; 3]> =
                serde_json::from_str(&entries[HEADER_ELECTRODES]).expect("electrodes JSON");
            assert_eq!(sites.len(), N_SITES);
            for (s, site) in sites.iter().zip(skin.sites()) {
                let d = (Vector3::from(*s) - site.position).norm();
                assert!(d <= HEADER_RESOLUTION, "{g:?}: site moved {d} m");
            }
            let points: Vec<[f64; 3]> =
                serde_json::from_str(&entries[HEADER_POINTS]).expect("points JSON");
            assert!(
                skin.points().len() <= MAX_HEADER_POINTS,
                "{g:?}: subsampled"
            );
            assert_eq!(points.len(), skin.points().len());
            for (p, q) in points.iter().zip(skin.points()) {
                assert!((Vector3::from(*p) - q.position).norm() <= HEADER_RESOLUTION);
            }
            // On the 1 um grid, so written short: the BioTac's table values exactly.
            for c in sites.iter().chain(&points).flatten() {
                assert_eq!((c * 1e6).round() / 1e6, *c, "{g:?}: {c} off the grid");
            }
            if g == SkinGeometry::Biotac {
                let e = &entries[HEADER_ELECTRODES];
                assert!(
                    e.starts_with("[[0.000993,-0.004855,-0.001116],[-0.0027,"),
                    "{e}"
                );
            }
            let bytes: usize = entries.values().map(String::len).sum();
            assert!(bytes < 1_000_000, "{g:?}: {bytes} bytes of header");
        }
    }

    #[test]
    fn sites_lie_under_the_skin() {
        for g in [SkinGeometry::Biotac, SkinGeometry::Dome, SkinGeometry::Pad] {
            let skin = Skin::new(g);
            for s in skin.sites() {
                let (q, _) = skin.project(&s.position);
                let depth = (q - s.position).norm();
                assert!(
                    (depth - SKIN_THICKNESS).abs() < 6e-4,
                    "{g:?}: site at {} is {depth} under the skin",
                    s.position
                );
            }
        }
    }
}
