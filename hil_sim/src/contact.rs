//! Contact between the outer skin and the drawer handle, a fixed rigid cylinder.
//!
//! The skin is a Winkler layer (a bed of independent springs): a surface point that penetrates the
//! handle by `d` presses with `p = k d` over its area. Against a cylinder this gives a normal force
//! that grows with the square of the penetration (for two crossed cylinders `F = k pi sqrt(R1 R2) d^2`),
//! between Hertz's `d^1.5` for a solid and the linear spring of a fluid bag; with
//! [`STIFFNESS`] = 1e8 N/m^3 a BioTac pressed 1 mm onto a 12 mm handle carries about 3 N, as the
//! real sensor does (it saturates near 10 N at 2 to 3 mm). Friction and the skin's shear are not
//! modelled: the handle only pushes along the normal.
//!
//! Several contact regions arise only when the handle cuts through the finger (penetration close
//! to the core, e.g. the handle pressed into the side of the fingertip): the points in contact are
//! split into connected regions over the surface's neighbour graph, all of them press on the
//! electrodes, and the ground truth reports the count and the centroid of the region carrying the
//! most force.

use nalgebra::{Isometry3, Unit, Vector3};
use tactile_config::HandleSection;

use crate::skin::Skin;

/// Winkler stiffness of the skin layer (N/m^3).
pub const STIFFNESS: f64 = 1.0e8;

/// The drawer handle: a fixed cylinder in the base frame, infinitely long.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Handle {
    /// A point on the axis (m).
    pub point: Vector3<f64>,
    /// Axis direction.
    pub axis: Unit<Vector3<f64>>,
    /// Radius (m).
    pub radius: f64,
}

impl Handle {
    /// From the (validated) configuration.
    pub fn from_config(h: &HandleSection) -> Self {
        Self {
            point: Vector3::from(h.position),
            axis: Unit::new_normalize(Vector3::from(h.axis)),
            radius: h.radius,
        }
    }

    /// The handle's outward normal at its top (base `+z` for a horizontal handle).
    pub fn up(&self) -> Vector3<f64> {
        let z = Vector3::z();
        let n = z - self.axis.into_inner() * self.axis.dot(&z);
        n.try_normalize(1e-12).unwrap_or(z)
    }

    /// The top of the handle at `along` metres from its reference point along the axis.
    pub fn top(&self, along: f64) -> Vector3<f64> {
        self.point + self.axis.into_inner() * along + self.up() * self.radius
    }
}

/// The result of one contact computation (finger frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    /// Total normal force (N).
    pub force: f64,
    /// Largest penetration (m).
    pub penetration: f64,
    /// Separate contact regions (0 without contact).
    pub regions: u32,
    /// Force-weighted centroid of the main region, on the skin (m).
    pub point: Vector3<f64>,
    /// Outward skin normal there.
    pub normal: Vector3<f64>,
    /// Skin area in contact (m^2).
    pub area: f64,
}

impl Contact {
    /// No contact.
    pub fn none() -> Self {
        Self {
            force: 0.0,
            penetration: 0.0,
            regions: 0,
            point: Vector3::zeros(),
            normal: Vector3::zeros(),
            area: 0.0,
        }
    }

    /// Whether the skin touches the handle.
    pub fn in_contact(&self) -> bool {
        self.regions > 0
    }
}

/// Computes contacts, keeping its scratch memory between calls.
#[derive(Debug, Clone)]
pub struct ContactSolver {
    /// Points in contact: `(index, force on that point in N)`.
    active: Vec<(u32, f64)>,
    /// Slot of each surface point in `active`, `u32::MAX` if not in contact.
    slot: Vec<u32>,
    parent: Vec<u32>,
    region_force: Vec<f64>,
    contact: Contact,
}

impl ContactSolver {
    /// A solver for `skin`.
    pub fn new(skin: &Skin) -> Self {
        Self {
            active: Vec::with_capacity(1024),
            slot: vec![u32::MAX; skin.points().len()],
            parent: Vec::with_capacity(1024),
            region_force: Vec::with_capacity(16),
            contact: Contact::none(),
        }
    }

    /// Points in contact after the last [`ContactSolver::compute`]: `(point index, force in N)`.
    pub fn active(&self) -> &[(u32, f64)] {
        &self.active
    }

    /// The last result.
    pub fn contact(&self) -> &Contact {
        &self.contact
    }

    /// Contact of `skin` at finger pose `pose` (base frame) with `handle`.
    pub fn compute(&mut self, skin: &Skin, pose: &Isometry3<f64>, handle: &Handle) -> Contact {
        for &(i, _) in &self.active {
            self.slot[i as usize] = u32::MAX;
        }
        self.active.clear();
        self.contact = Contact::none();
        // The handle in the finger frame.
        let inv = pose.inverse();
        let c = inv * nalgebra::Point3::from(handle.point);
        let axis = Axis {
            point: c.coords,
            direction: inv.rotation * handle.axis.into_inner(),
            radius: handle.radius,
        };
        let (deepest, area) = self.penetrate(skin, &axis);
        if self.active.is_empty() {
            return self.contact;
        }
        self.connect(skin);
        let (regions, force, main_root) = self.regions();
        let points = skin.points();
        let mut centroid = Vector3::zeros();
        let mut w = 0.0;
        for a in 0..self.active.len() {
            if find(&mut self.parent, a as u32) == main_root {
                let (i, f) = self.active[a];
                centroid += points[i as usize].position * f;
                w += f;
            }
        }
        let (point, normal) = skin.project(&(centroid / w));
        self.contact = Contact {
            force,
            penetration: deepest,
            regions,
            point,
            normal,
            area,
        };
        self.contact
    }

    /// The surface points inside the handle into `active` with their forces; the deepest
    /// penetration and the area in contact.
    fn penetrate(&mut self, skin: &Skin, axis: &Axis) -> (f64, f64) {
        let (bc, br) = skin.bounding_sphere();
        let (mut deepest, mut area) = (0.0_f64, 0.0);
        if axis.distance(&bc) > axis.radius + br {
            return (deepest, area);
        }
        let points = skin.points();
        for cl in skin.clusters() {
            if axis.distance(&cl.center) > axis.radius + cl.radius {
                continue;
            }
            let first = cl.start as usize;
            for (k, sp) in points[first..cl.end as usize].iter().enumerate() {
                let i = first + k;
                let d = axis.radius - axis.distance(&sp.position);
                if d > 0.0 {
                    let f = STIFFNESS * d * sp.area;
                    self.slot[i] = self.active.len() as u32;
                    self.active.push((i as u32, f));
                    deepest = deepest.max(d);
                    area += sp.area;
                }
            }
        }
        (deepest, area)
    }

    /// Connected regions of the active points over the surface's neighbour graph
    /// (union-find into `parent`).
    fn connect(&mut self, skin: &Skin) {
        self.parent.clear();
        self.parent.extend(0..self.active.len() as u32);
        for a in 0..self.active.len() {
            let i = self.active[a].0 as usize;
            for &nb in skin.neighbours(i) {
                let b = self.slot[nb as usize];
                if b != u32::MAX {
                    union(&mut self.parent, a as u32, b);
                }
            }
        }
    }

    /// The number of regions, the total force and the root of the main (strongest) region.
    fn regions(&mut self) -> (u32, f64, u32) {
        self.region_force.clear();
        let mut roots: [u32; 16] = [u32::MAX; 16];
        let mut regions = 0u32;
        let mut force = 0.0;
        for a in 0..self.active.len() {
            let root = find(&mut self.parent, a as u32);
            let k = match roots[..self.region_force.len()]
                .iter()
                .position(|&x| x == root)
            {
                Some(k) => k,
                None => {
                    regions += 1;
                    if self.region_force.len() < roots.len() {
                        roots[self.region_force.len()] = root;
                        self.region_force.push(0.0);
                        self.region_force.len() - 1
                    } else {
                        // More than 16 regions: lump the rest into the last one.
                        roots.len() - 1
                    }
                }
            };
            self.region_force[k] += self.active[a].1;
            force += self.active[a].1;
        }
        let main = self
            .region_force
            .iter()
            .enumerate()
            .fold(
                (0, f64::MIN),
                |best, (k, &f)| if f > best.1 { (k, f) } else { best },
            )
            .0;
        (regions, force, roots[main])
    }
}

/// The handle's axis in the finger frame.
struct Axis {
    point: Vector3<f64>,
    /// Unit.
    direction: Vector3<f64>,
    radius: f64,
}

impl Axis {
    fn distance(&self, p: &Vector3<f64>) -> f64 {
        let w = p - self.point;
        let along = w.dot(&self.direction);
        (w.norm_squared() - along * along).max(0.0).sqrt()
    }
}

fn find(parent: &mut [u32], mut a: u32) -> u32 {
    while parent[a as usize] != a {
        let up = parent[parent[a as usize] as usize];
        parent[a as usize] = up;
        a = up;
    }
    a
}

fn union(parent: &mut [u32], a: u32, b: u32) {
    let ra = find(parent, a);
    let rb = find(parent, b);
    if ra != rb {
        parent[ra.max(rb) as usize] = ra.min(rb);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use tactile_config::SkinGeometry;

    use crate::skin::BIOTAC_RADIUS;

    fn handle() -> Handle {
        Handle {
            point: Vector3::new(0.0, 0.0, 0.0),
            axis: Vector3::y_axis(),
            radius: 0.012,
        }
    }

    /// Finger along base x, pad down, the point x = -6 mm of the pad `depth` into the handle top.
    fn pose(depth: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.006, 0.0, 0.012 + BIOTAC_RADIUS - depth),
            UnitQuaternion::identity(),
        )
    }

    #[test]
    fn force_grows_with_depth_like_crossed_cylinders() {
        let skin = Skin::new(SkinGeometry::Biotac);
        let mut solver = ContactSolver::new(&skin);
        let h = handle();
        assert!(!solver.compute(&skin, &pose(-0.001), &h).in_contact());
        let mut last = 0.0;
        for k in 1..=10 {
            let d = k as f64 * 0.0002;
            let c = solver.compute(&skin, &pose(d), &h);
            assert_eq!(c.regions, 1);
            assert!(c.force > last, "force not increasing at {d}");
            last = c.force;
            // F = k pi sqrt(R1 R2) d^2 for crossed cylinders under a Winkler layer.
            let analytic =
                STIFFNESS * std::f64::consts::PI * (BIOTAC_RADIUS * 0.012).sqrt() * d * d;
            let rel = (c.force - analytic).abs() / analytic;
            assert!(rel < 0.12, "depth {d}: {} N vs {analytic} N", c.force);
            assert!((c.penetration - d).abs() < 5e-5);
            // The contact sits under the pressed point.
            assert!(
                (c.point - Vector3::new(-0.006, 0.0, -BIOTAC_RADIUS)).norm() < 3e-4,
                "{}",
                c.point
            );
        }
        let at_1mm = solver.compute(&skin, &pose(0.001), &h).force;
        assert!((2.0..5.0).contains(&at_1mm), "{at_1mm} N at 1 mm");
    }

    #[test]
    fn a_handle_through_the_finger_makes_two_regions() {
        let skin = Skin::new(SkinGeometry::Biotac);
        let mut solver = ContactSolver::new(&skin);
        // A thin handle (2 mm) along base z crossing the cylinder section at y = 0: it enters the
        // pad and leaves through the nail side.
        let h = Handle {
            point: Vector3::new(-0.008, 0.0, 0.0),
            axis: Vector3::z_axis(),
            radius: 0.002,
        };
        let c = solver.compute(&skin, &Isometry3::identity(), &h);
        assert_eq!(c.regions, 2, "{c:?}");
    }
}
