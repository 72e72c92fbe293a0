//! Skin coordinates `(u, v)`: where on the skin a place is, in the sensor file's terms
//! (`[coordinates]`, `sensors/README.md`), computed on the mesh, so that any shape a file
//! describes has them.
//!
//! - **meridian** (fingertips): `v` is the roll angle about the finger's `x` axis, 0 on the
//!   `-z` side (the pad's centre line), positive toward `+y`; `u` is the arc length along the
//!   skin in the half-plane of that roll (its *meridian*), from where the meridian crosses
//!   `x = 0`, positive toward `+x` (the tip).
//! - **planar** (flat pads): `u` is the position along `x` of the skin point at `y = 0` on the
//!   sensing side, `v` the finger's yaw about the skin's normal there (a flat pad touches a
//!   cylinder along a line, whose place and angle are all there is).

use std::collections::HashMap;

use nalgebra::Vector3;

use crate::mesh::Mesh;

/// A tiny offset of the meridian's plane, so that no vertex lies exactly on it (the polyline
/// then crosses edges only, and adjacent faces share each crossing).
const ROLL_NUDGE: f64 = 1e-9;

/// How the skin's places are named.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Chart {
    /// Arc length along the meridian at a roll angle.
    Meridian,
    /// Position along `x` and a yaw.
    Planar,
}

/// A place on the skin: the point, the outward normal, and the yaw about it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Place {
    /// Point on the outer skin (finger frame, m).
    pub point: Vector3<f64>,
    /// Outward unit normal there.
    pub normal: Vector3<f64>,
    /// Rotation of the finger about the normal (rad); zero but on a planar chart.
    pub yaw: f64,
}

/// One piece of a meridian: from `a` to `b` (metres) across face `face`, with the keys of the
/// edges it crosses (vertex pairs, smaller first).
#[derive(Debug, Clone, Copy)]
struct Piece {
    a: Vector3<f64>,
    b: Vector3<f64>,
    keys: [(u32, u32); 2],
    face: usize,
}

/// The meridian at roll `v` over the faces in `skin`, as an ordered polyline from its `-x` end
/// to its `+x` end: the points and, for each span between two, its face. Empty when the
/// half-plane misses the skin.
pub(crate) fn meridian(mesh: &Mesh, skin: &[bool], v: f64) -> (Vec<Vector3<f64>>, Vec<usize>) {
    let v = v + ROLL_NUDGE;
    let d = Vector3::new(0.0, v.sin(), -v.cos());
    let m = Vector3::new(0.0, v.cos(), v.sin());
    let mut pieces = Vec::new();
    for (f, face) in mesh.faces().iter().enumerate() {
        if !skin.get(f).copied().unwrap_or(false) {
            continue;
        }
        let p = mesh.corners(f);
        let s = p.map(|q| q.dot(&m));
        let mut cross = Vec::with_capacity(2);
        for k in 0..3 {
            let (i, j) = (k, (k + 1) % 3);
            if (s[i] < 0.0) != (s[j] < 0.0) {
                let t = s[i] / (s[i] - s[j]);
                let key = (face[i].min(face[j]), face[i].max(face[j]));
                cross.push((p[i] + (p[j] - p[i]) * t, key));
            }
        }
        if let [(a, ka), (b, kb)] = cross[..]
            && (a + b).dot(&d) > 0.0
        {
            pieces.push(Piece {
                a,
                b,
                keys: [ka, kb],
                face: f,
            });
        }
    }
    chain(&pieces)
}

/// The pieces joined at their shared edges into the longest run, ordered by increasing `x`.
fn chain(pieces: &[Piece]) -> (Vec<Vector3<f64>>, Vec<usize>) {
    let mut at: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
    for (i, p) in pieces.iter().enumerate() {
        for k in p.keys {
            at.entry(k).or_default().push(i);
        }
    }
    let mut used = vec![false; pieces.len()];
    let mut best: (Vec<Vector3<f64>>, Vec<usize>) = (Vec::new(), Vec::new());
    for start in 0..pieces.len() {
        if used[start] {
            continue;
        }
        used[start] = true;
        // Grow both ways from the start piece.
        let mut points = std::collections::VecDeque::from([pieces[start].a, pieces[start].b]);
        let mut faces = std::collections::VecDeque::from([pieces[start].face]);
        for (end, forward) in [
            (pieces[start].keys[1], true),
            (pieces[start].keys[0], false),
        ] {
            let mut key = end;
            while let Some(&next) = at
                .get(&key)
                .and_then(|list| list.iter().find(|&&i| !used[i]))
            {
                used[next] = true;
                let p = &pieces[next];
                let (far, far_key) = if p.keys[0] == key {
                    (p.b, p.keys[1])
                } else {
                    (p.a, p.keys[0])
                };
                if forward {
                    points.push_back(far);
                    faces.push_back(p.face);
                } else {
                    points.push_front(far);
                    faces.push_front(p.face);
                }
                key = far_key;
            }
        }
        if points.len() > best.0.len() {
            best = (points.into(), faces.into());
        }
    }
    let (mut points, mut faces) = best;
    if points.len() >= 2 && points[0].x > points[points.len() - 1].x {
        points.reverse();
        faces.reverse();
    }
    (points, faces)
}

/// Arc length along `points` from its start to each point.
fn arc_lengths(points: &[Vector3<f64>]) -> Vec<f64> {
    let mut out = Vec::with_capacity(points.len());
    let mut total = 0.0;
    for (i, p) in points.iter().enumerate() {
        if i > 0 {
            total += (p - points[i - 1]).norm();
        }
        out.push(total);
    }
    out
}

/// The arc length along the polyline at which it crosses `x = 0` (the first crossing), or
/// `None` when it does not.
fn origin(points: &[Vector3<f64>], s: &[f64]) -> Option<f64> {
    (1..points.len()).find_map(|i| {
        let (a, b) = (points[i - 1], points[i]);
        (a.x <= 0.0 && b.x >= 0.0).then(|| {
            let t = if b.x > a.x { -a.x / (b.x - a.x) } else { 0.0 };
            s[i - 1] + (s[i] - s[i - 1]) * t
        })
    })
}

/// The place at meridian coordinates `(u, v)`, or `None` off the skin.
pub(crate) fn meridian_place(mesh: &Mesh, skin: &[bool], u: f64, v: f64) -> Option<Place> {
    let (points, faces) = meridian(mesh, skin, v);
    if points.len() < 2 {
        return None;
    }
    let s = arc_lengths(&points);
    let target = origin(&points, &s)? + u;
    let i = (1..points.len()).find(|&i| s[i] >= target && s[i - 1] <= target)?;
    let span = s[i] - s[i - 1];
    let t = if span > 0.0 {
        (target - s[i - 1]) / span
    } else {
        0.0
    };
    let point = points[i - 1] + (points[i] - points[i - 1]) * t;
    Some(Place {
        point,
        normal: mesh.normal_at(faces[i - 1], &point),
        yaw: 0.0,
    })
}

/// The meridian coordinates of skin point `p`: the roll angle of `p` and the arc length of the
/// meridian's point nearest to it; `None` when that meridian misses the skin.
pub(crate) fn meridian_coordinates(
    mesh: &Mesh,
    skin: &[bool],
    p: &Vector3<f64>,
) -> Option<[f64; 2]> {
    let v = p.y.atan2(-p.z);
    let (points, _) = meridian(mesh, skin, v);
    if points.len() < 2 {
        return None;
    }
    let s = arc_lengths(&points);
    let zero = origin(&points, &s)?;
    let mut best = (f64::INFINITY, 0.0);
    for i in 1..points.len() {
        let (a, b) = (points[i - 1], points[i]);
        let ab = b - a;
        let t = if ab.norm_squared() > 0.0 {
            ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let d = (a + ab * t - p).norm();
        if d < best.0 {
            best = (d, s[i - 1] + (s[i] - s[i - 1]) * t);
        }
    }
    Some([best.1 - zero, v])
}

/// The place at planar coordinates `(u, v)`: the skin point at `x = u`, `y = 0` lowest along
/// `z` (the sensing side), or `None` off the skin.
pub(crate) fn planar_place(mesh: &Mesh, skin: &[bool], u: f64, v: f64) -> Option<Place> {
    let mut best: Option<(f64, usize)> = None;
    for f in (0..mesh.faces().len()).filter(|&f| skin.get(f).copied().unwrap_or(false)) {
        let [a, b, c] = mesh.corners(f);
        // Barycentric coordinates of (u, 0) in the triangle's projection on z = 0.
        let det = (b.y - c.y) * (a.x - c.x) + (c.x - b.x) * (a.y - c.y);
        if det.abs() < 1e-18 {
            continue;
        }
        let l1 = ((b.y - c.y) * (u - c.x) + (c.x - b.x) * (0.0 - c.y)) / det;
        let l2 = ((c.y - a.y) * (u - c.x) + (a.x - c.x) * (0.0 - c.y)) / det;
        let l3 = 1.0 - l1 - l2;
        if l1 < -1e-12 || l2 < -1e-12 || l3 < -1e-12 {
            continue;
        }
        let z = l1 * a.z + l2 * b.z + l3 * c.z;
        if best.is_none_or(|(bz, _)| z < bz) {
            best = Some((z, f));
        }
    }
    best.map(|(z, f)| {
        let point = Vector3::new(u, 0.0, z);
        Place {
            point,
            normal: mesh.normal_at(f, &point),
            yaw: v,
        }
    })
}
