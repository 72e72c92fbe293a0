//! The outer surface of a sensor as a closed triangle mesh: read from STL, checked, sampled into
//! surface points, and asked for the closest point.

use std::collections::HashMap;
use std::io::Cursor;

use nalgebra::Vector3;

/// Faces whose normals differ by less than this share their vertices' normals when the mesh is
/// sampled (smooth shading of a tessellated curved surface); across a sharper edge (a pad's
/// rim) each side keeps its own.
const CREASE_DEG: f64 = 30.0;

/// Why a mesh is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeshError {
    /// Not STL (neither binary nor ASCII) or cut short.
    #[error("not a readable STL file (binary or ASCII): {0}")]
    Read(String),
    /// No triangles.
    #[error("the mesh has no triangles")]
    Empty,
    /// A vertex with a NaN or infinite coordinate.
    #[error("vertex {index} {position_mm:?} (mm) is not finite")]
    NonFinite {
        /// 0-based index among the distinct vertices.
        index: usize,
        /// Its coordinates as read, scaled to mm.
        position_mm: [f64; 3],
    },
    /// An edge on fewer or more than two triangles: a hole, or a non-manifold edge.
    #[error(
        "the mesh is not closed: the edge from {a_mm:?} to {b_mm:?} (mm) belongs to {faces} \
         triangle(s) where a closed surface has exactly 2; close the hole (or remove the extra \
         sheet) in the CAD tool and export again"
    )]
    Open {
        /// One end (mm).
        a_mm: [f64; 3],
        /// The other end (mm).
        b_mm: [f64; 3],
        /// Triangles on it.
        faces: usize,
    },
    /// Two triangles run along a shared edge in the same direction.
    #[error(
        "the triangles are not consistently wound: two of them run along the edge from {a_mm:?} \
         to {b_mm:?} (mm) in the same direction; export with consistent (outward, \
         counter-clockwise) winding"
    )]
    Winding {
        /// One end (mm).
        a_mm: [f64; 3],
        /// The other end (mm).
        b_mm: [f64; 3],
    },
    /// The triangles enclose no volume or face inward.
    #[error(
        "the triangles enclose a signed volume of {volume_mm3:.3} mm^3: {}",
        if *volume_mm3 < 0.0 {
            "they are wound inward (clockwise seen from outside); reverse the winding"
        } else {
            "the surface has no inside"
        }
    )]
    Volume {
        /// Signed volume (mm^3); positive for outward winding.
        volume_mm3: f64,
    },
}

/// A closed, consistently wound triangle mesh (finger frame, m).
#[derive(Debug, Clone, PartialEq)]
pub struct Mesh {
    vertices: Vec<Vector3<f64>>,
    faces: Vec<[u32; 3]>,
    /// Unit normal of each face from its winding (zero for a degenerate face).
    normals: Vec<Vector3<f64>>,
    areas: Vec<f64>,
    /// The smoothed normal at each corner of each face ([`Mesh::normal_at`]).
    corner_normals: Vec<[Vector3<f64>; 3]>,
}

/// A sample of the surface: a small patch of one face.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceSample {
    /// Position (m).
    pub position: Vector3<f64>,
    /// Outward unit normal (smoothed across faces meeting at less than 30 degrees).
    pub normal: Vector3<f64>,
    /// Area the sample stands for (m^2).
    pub area: f64,
    /// The face it lies on.
    pub face: u32,
}

impl Mesh {
    /// Read binary or ASCII STL whose coordinates are in units of `metres_per_unit` metres
    /// (`1e-3` for millimetres), and check it ([`Mesh::new`]).
    ///
    /// # Errors
    ///
    /// [`MeshError::Read`] for what is not STL, and those of [`Mesh::new`].
    pub fn read_stl(bytes: &[u8], metres_per_unit: f64) -> Result<Self, MeshError> {
        let indexed = stl_io::read_stl(&mut Cursor::new(bytes))
            .map_err(|e| MeshError::Read(e.to_string()))?;
        let vertices = indexed
            .vertices
            .iter()
            .map(|v| {
                Vector3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2])) * metres_per_unit
            })
            .collect();
        let faces = indexed
            .faces
            .iter()
            .map(|f| f.vertices.map(|i| i as u32))
            .collect();
        Self::new(vertices, faces)
    }

    /// A mesh from its vertices (m) and triangles (vertex indices, counter-clockwise seen from
    /// outside), checked: finite, closed (every edge on exactly two triangles), consistently
    /// wound, enclosing a positive volume.
    ///
    /// # Errors
    ///
    /// The [`MeshError`] of the first check that fails. An index past the vertices counts as an
    /// open edge.
    pub fn new(vertices: Vec<Vector3<f64>>, faces: Vec<[u32; 3]>) -> Result<Self, MeshError> {
        let mm = |v: &Vector3<f64>| [v.x, v.y, v.z].map(|c| c * 1e3);
        if faces.is_empty() {
            return Err(MeshError::Empty);
        }
        if let Some(index) = vertices
            .iter()
            .position(|v| !v.iter().all(|c| c.is_finite()))
        {
            return Err(MeshError::NonFinite {
                index,
                position_mm: mm(&vertices[index]),
            });
        }
        let at = |i: u32| {
            vertices
                .get(i as usize)
                .copied()
                .unwrap_or_else(Vector3::zeros)
        };
        // Each directed edge once, and its reverse once: closed and consistently wound.
        let mut directed: HashMap<(u32, u32), usize> = HashMap::with_capacity(faces.len() * 3);
        for f in &faces {
            for k in 0..3 {
                *directed.entry((f[k], f[(k + 1) % 3])).or_default() += 1;
            }
        }
        let mut edges: Vec<(&(u32, u32), &usize)> = directed.iter().collect();
        edges.sort_unstable();
        for (&(a, b), &n) in edges {
            let out_of_range = a as usize >= vertices.len() || b as usize >= vertices.len();
            if n > 1 {
                return Err(MeshError::Winding {
                    a_mm: mm(&at(a)),
                    b_mm: mm(&at(b)),
                });
            }
            if out_of_range || !directed.contains_key(&(b, a)) {
                let undirected = n + directed.get(&(b, a)).copied().unwrap_or(0);
                return Err(MeshError::Open {
                    a_mm: mm(&at(a)),
                    b_mm: mm(&at(b)),
                    faces: undirected,
                });
            }
        }
        let mut normals = Vec::with_capacity(faces.len());
        let mut areas = Vec::with_capacity(faces.len());
        let mut volume = 0.0;
        for f in &faces {
            let [a, b, c] = f.map(at);
            let cross = (b - a).cross(&(c - a));
            let norm = cross.norm();
            areas.push(0.5 * norm);
            normals.push(if norm > 0.0 {
                cross / norm
            } else {
                Vector3::zeros()
            });
            volume += a.dot(&b.cross(&c)) / 6.0;
        }
        let area: f64 = areas.iter().sum();
        // A closed surface of positive area encloses some volume; compare with the volume of a
        // sphere of that area so that the test does not depend on the unit.
        let sphere =
            (area / (4.0 * std::f64::consts::PI)).powf(1.5) * 4.0 / 3.0 * std::f64::consts::PI;
        if volume.is_nan() || volume <= 1e-6 * sphere {
            return Err(MeshError::Volume {
                volume_mm3: volume * 1e9,
            });
        }
        let mut mesh = Self {
            vertices,
            faces,
            normals,
            areas,
            corner_normals: Vec::new(),
        };
        mesh.corner_normals = mesh.smoothed_corner_normals();
        Ok(mesh)
    }

    /// The vertices (m).
    pub fn vertices(&self) -> &[Vector3<f64>] {
        &self.vertices
    }

    /// The triangles (vertex indices, counter-clockwise seen from outside).
    pub fn faces(&self) -> &[[u32; 3]] {
        &self.faces
    }

    /// Unit outward normal of face `f` (zero for a degenerate face).
    pub fn normal(&self, f: usize) -> Vector3<f64> {
        self.normals[f]
    }

    /// Area of face `f` (m^2).
    pub fn face_area(&self, f: usize) -> f64 {
        self.areas[f]
    }

    /// The three corners of face `f` (m).
    pub fn corners(&self, f: usize) -> [Vector3<f64>; 3] {
        self.faces[f].map(|i| self.vertices[i as usize])
    }

    /// The faces whose outward normal lies within `within` radians of the unit `axis` (strictly
    /// less than `within` when `strict`), degenerate faces never.
    pub fn faces_facing(&self, axis: &Vector3<f64>, within: f64, strict: bool) -> Vec<bool> {
        let cos = within.cos();
        self.normals
            .iter()
            .map(|n| {
                let d = n.dot(axis);
                n.norm_squared() > 0.0
                    && if strict {
                        d > cos + 1e-12
                    } else {
                        d >= cos - 1e-12
                    }
            })
            .collect()
    }

    /// Samples of the faces in `mask`, at most `spacing` metres apart along every edge: each
    /// face cut into `n * n` equal triangles (`n` its longest edge over `spacing`, rounded up),
    /// a sample at each one's centroid, standing for its area, with the normal interpolated
    /// from the face's smoothed corner normals.
    pub fn sample(&self, mask: &[bool], spacing: f64) -> Vec<SurfaceSample> {
        let corner_normals = &self.corner_normals;
        let mut out = Vec::new();
        for (f, _) in mask
            .iter()
            .enumerate()
            .filter(|(f, m)| **m && self.areas[*f] > 0.0)
        {
            let [a, b, c] = self.corners(f);
            let longest = (b - a).norm().max((c - b).norm()).max((a - c).norm());
            let n = (longest / spacing).ceil().max(1.0) as usize;
            let area = self.areas[f] / (n * n) as f64;
            let cn = corner_normals[f];
            let mut push = |s: f64, t: f64| {
                let position = a + (b - a) * s + (c - a) * t;
                let blended = cn[0] * (1.0 - s - t) + cn[1] * s + cn[2] * t;
                let norm = blended.norm();
                out.push(SurfaceSample {
                    position,
                    normal: if norm > 0.0 {
                        blended / norm
                    } else {
                        self.normals[f]
                    },
                    area,
                    face: f as u32,
                });
            };
            let nf = n as f64;
            for i in 0..n {
                for j in 0..n - i {
                    push((i as f64 + 1.0 / 3.0) / nf, (j as f64 + 1.0 / 3.0) / nf);
                    if i + j + 2 <= n {
                        push((i as f64 + 2.0 / 3.0) / nf, (j as f64 + 2.0 / 3.0) / nf);
                    }
                }
            }
        }
        out
    }

    /// The smoothed normal at each corner of each face: the area-weighted mean of the normals
    /// of the faces at that vertex that meet this face at less than [`CREASE_DEG`].
    fn smoothed_corner_normals(&self) -> Vec<[Vector3<f64>; 3]> {
        let mut at_vertex: Vec<Vec<u32>> = vec![Vec::new(); self.vertices.len()];
        for (f, face) in self.faces.iter().enumerate() {
            for &v in face {
                at_vertex[v as usize].push(f as u32);
            }
        }
        let cos = CREASE_DEG.to_radians().cos();
        self.faces
            .iter()
            .enumerate()
            .map(|(f, face)| {
                let own = self.normals[f];
                face.map(|v| {
                    let sum: Vector3<f64> = at_vertex[v as usize]
                        .iter()
                        .map(|&g| g as usize)
                        .filter(|&g| self.normals[g].dot(&own) > cos)
                        .map(|g| self.normals[g] * self.areas[g])
                        .sum();
                    let n = sum.norm();
                    if n > 0.0 { sum / n } else { own }
                })
            })
            .collect()
    }

    /// The smoothed outward normal at point `p` of face `f` (the corner normals interpolated
    /// at `p`'s barycentric coordinates; the face's own normal where they cancel).
    pub fn normal_at(&self, f: usize, p: &Vector3<f64>) -> Vector3<f64> {
        let [a, b, c] = self.corners(f);
        let (v0, v1, v2) = (b - a, c - a, p - a);
        let (d00, d01, d11) = (v0.dot(&v0), v0.dot(&v1), v1.dot(&v1));
        let (d20, d21) = (v2.dot(&v0), v2.dot(&v1));
        let den = d00 * d11 - d01 * d01;
        if den <= 0.0 {
            return self.normals[f];
        }
        let s = (d11 * d20 - d01 * d21) / den;
        let t = (d00 * d21 - d01 * d20) / den;
        let cn = self.corner_normals[f];
        let n = cn[0] * (1.0 - s - t) + cn[1] * s + cn[2] * t;
        let norm = n.norm();
        if norm > 0.0 {
            n / norm
        } else {
            self.normals[f]
        }
    }

    /// The closest point to `p` on the faces in `mask` and its distance; `None` when the mask
    /// selects no face. Every face is tried: for checks, not for loops.
    pub fn closest(&self, mask: &[bool], p: &Vector3<f64>) -> Option<(Vector3<f64>, f64)> {
        (0..self.faces.len())
            .filter(|&f| mask.get(f).copied().unwrap_or(false))
            .map(|f| {
                let [a, b, c] = self.corners(f);
                let q = closest_on_triangle(p, &a, &b, &c);
                (q, (q - p).norm())
            })
            .min_by(|x, y| x.1.total_cmp(&y.1))
    }

    /// The mesh as binary STL in units of `metres_per_unit` metres (what [`Mesh::read_stl`]
    /// reads back).
    pub fn to_stl(&self, metres_per_unit: f64) -> Vec<u8> {
        let scale = |v: &Vector3<f64>| {
            stl_io::Vertex::new([v.x, v.y, v.z].map(|c| (c / metres_per_unit) as f32))
        };
        let triangles: Vec<stl_io::Triangle> = (0..self.faces.len())
            .map(|f| {
                let n = self.normals[f];
                stl_io::Triangle {
                    normal: stl_io::Normal::new([n.x as f32, n.y as f32, n.z as f32]),
                    vertices: self.corners(f).map(|v| scale(&v)),
                }
            })
            .collect();
        let mut out = Vec::new();
        // Writing into a Vec cannot fail.
        let _ = stl_io::write_stl(&mut out, triangles.iter());
        out
    }
}

/// The point of triangle `a b c` closest to `p` (Ericson, Real-Time Collision Detection, 5.1.5).
pub fn closest_on_triangle(
    p: &Vector3<f64>,
    a: &Vector3<f64>,
    b: &Vector3<f64>,
    c: &Vector3<f64>,
) -> Vector3<f64> {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(&ap);
    let d2 = ac.dot(&ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = p - b;
    let d3 = ab.dot(&bp);
    let d4 = ac.dot(&bp);
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let d5 = ab.dot(&cp);
    let d6 = ac.dot(&cp);
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = va + vb + vc;
    if denom == 0.0 {
        // Degenerate (zero-area) triangle: its nearest corner.
        return [*a, *b, *c]
            .into_iter()
            .min_by(|x, y| (x - p).norm_squared().total_cmp(&(y - p).norm_squared()))
            .unwrap_or(*a);
    }
    let v = vb / denom;
    let w = vc / denom;
    a + ab * v + ac * w
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit cube (m), outward winding.
    fn cube() -> (Vec<Vector3<f64>>, Vec<[u32; 3]>) {
        let v = (0..8)
            .map(|i| Vector3::new(f64::from(i & 1), f64::from((i >> 1) & 1), f64::from(i >> 2)))
            .collect();
        let quads = [
            [0, 2, 3, 1], // z = 0, normal -z
            [4, 5, 7, 6], // z = 1
            [0, 1, 5, 4], // y = 0
            [2, 6, 7, 3], // y = 1
            [0, 4, 6, 2], // x = 0
            [1, 3, 7, 5], // x = 1
        ];
        let mut faces = Vec::new();
        for q in quads {
            faces.push([q[0], q[1], q[2]]);
            faces.push([q[0], q[2], q[3]]);
        }
        (v, faces)
    }

    #[test]
    fn a_cube_is_closed_and_samples_cover_its_area() {
        let (v, f) = cube();
        let m = Mesh::new(v, f).expect("cube");
        let all = vec![true; m.faces().len()];
        let s = m.sample(&all, 0.1);
        let area: f64 = s.iter().map(|p| p.area).sum();
        assert!((area - 6.0).abs() < 1e-9, "{area}");
        let bottom = m.faces_facing(&-Vector3::z(), 10f64.to_radians(), false);
        assert_eq!(bottom.iter().filter(|b| **b).count(), 2);
        let (q, d) = m
            .closest(&all, &Vector3::new(0.5, 0.5, -2.0))
            .expect("faces");
        assert!((d - 2.0).abs() < 1e-12 && q.z.abs() < 1e-12);
        // Written and read back as STL (mm), the same mesh within f32 precision.
        let back = Mesh::read_stl(&m.to_stl(1e-3), 1e-3).expect("STL round trip");
        assert_eq!(back.faces().len(), 12);
    }

    #[test]
    fn holes_winding_and_inside_out_meshes_are_refused() {
        let (v, mut f) = cube();
        f.pop();
        assert!(matches!(
            Mesh::new(v.clone(), f),
            Err(MeshError::Open { faces: 1, .. })
        ));
        let (_, mut f) = cube();
        f[0].swap(1, 2);
        assert!(matches!(
            Mesh::new(v.clone(), f),
            Err(MeshError::Winding { .. })
        ));
        let (_, f) = cube();
        let inward: Vec<[u32; 3]> = f.iter().map(|t| [t[0], t[2], t[1]]).collect();
        let e = Mesh::new(v.clone(), inward).expect_err("inside out");
        assert!(e.to_string().contains("wound inward"), "{e}");
        let mut bad = v;
        bad[3].y = f64::NAN;
        assert!(matches!(
            Mesh::new(bad, f),
            Err(MeshError::NonFinite { index: 3, .. })
        ));
        assert!(matches!(
            Mesh::read_stl(b"not an stl", 1e-3),
            Err(MeshError::Read(_)) | Err(MeshError::Empty)
        ));
    }
}
