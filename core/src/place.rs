//! Places on the skin and the latent states felt there: the map a model carries so that a
//! target can be named by where to touch (`tactilectl target at U V`) and the current contact's
//! place can be shown.
//!
//! The trainer fits it from the demonstrations (`tactile-train`, `trainer/src/place_map.rs`):
//! each in-contact sample's contact point estimated from its electrodes, in the sensor file's
//! skin coordinates `(u, v)` (`sensors/README.md`), its pressure `p` and its latent state `z`.
//! It is a regular grid over `(u, v)`; at each node a local linear fit in pressure,
//! `z(p) = latent + slope (p - pressure_ref)`, and the pressures demonstrated there. Between
//! nodes the map is bilinear. A node no demonstration came near is not *supported*: a place in
//! a cell with an unsupported corner, or outside the grid, is refused, as is a pressure outside
//! the range demonstrated there.
//!
//! The way back, [`PlaceMap::place_of`], finds the place whose latent state at the current
//! pressure is nearest the current one (Gauss-Newton on the bilinear map from the nearest
//! node), so that `tactilectl status` shows places in the coordinates targets are given in.
//! Both directions are plain loops over fixed-size values: no allocation.

use std::fmt;

use crate::{LATENT_DIM, Latent};

/// Most grid nodes along either axis a model file may carry.
pub const MAX_NODES: usize = 32;

/// The place map of a model (module docs). Nodes are stored `u`-major: node `(i, j)` (the
/// `i`-th along `u`, the `j`-th along `v`) is entry `i * nv + j`.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaceMap {
    /// The sensor the places belong to (its file's `name`).
    pub sensor: String,
    /// `u` of the first and the last node (m).
    pub u: [f64; 2],
    /// `v` of the first and the last node (rad).
    pub v: [f64; 2],
    /// Nodes along `u` (2..=[`MAX_NODES`]).
    pub nu: usize,
    /// Nodes along `v` (2..=[`MAX_NODES`]).
    pub nv: usize,
    /// Pressure at which [`PlaceMap::latent`] is given (counts).
    pub pressure_ref: f64,
    /// Latent state at each node at [`PlaceMap::pressure_ref`].
    pub latent: Vec<[f64; LATENT_DIM]>,
    /// Change of the latent state per count of pressure at each node.
    pub slope: Vec<[f64; LATENT_DIM]>,
    /// Pressures demonstrated at each node: lowest, typical (median), highest (counts).
    pub pressure: Vec<[f64; 3]>,
    /// Whether demonstrations reach each node.
    pub supported: Vec<bool>,
    /// How the map was made (trainer, samples, grid).
    pub source: String,
}

/// Why a place cannot be a target.
#[derive(Debug, Clone, PartialEq)]
pub enum PlaceError {
    /// A coordinate or the pressure is not a finite number.
    NotFinite,
    /// The place lies outside the grid of demonstrated places, or in a part of it no
    /// demonstration reached.
    NotDemonstrated {
        /// `u` asked (m).
        u: f64,
        /// `v` asked (rad).
        v: f64,
        /// The grid's `u` range (m).
        u_range: [f64; 2],
        /// The grid's `v` range (rad).
        v_range: [f64; 2],
        /// Inside the grid (a gap between demonstrations) rather than beyond it.
        inside: bool,
    },
    /// The pressure is outside what was demonstrated at that place.
    Pressure {
        /// Pressure asked (counts).
        pressure: f64,
        /// Lowest and highest pressure demonstrated there (counts).
        range: [f64; 2],
    },
}

impl fmt::Display for PlaceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NotFinite => write!(f, "the place and pressure must be finite numbers"),
            Self::NotDemonstrated {
                u,
                v,
                u_range,
                v_range,
                inside,
            } => {
                write!(
                    f,
                    "(u, v) = ({:.2} mm, {:.1} degrees) is {}: the model knows places with u \
                     {:.1} to {:.1} mm and v {:.1} to {:.1} degrees where demonstrations touched",
                    u * 1e3,
                    v.to_degrees(),
                    if *inside {
                        "between the demonstrated places, where no demonstration came near"
                    } else {
                        "outside the demonstrated places"
                    },
                    u_range[0] * 1e3,
                    u_range[1] * 1e3,
                    v_range[0].to_degrees(),
                    v_range[1].to_degrees()
                )
            }
            Self::Pressure { pressure, range } => write!(
                f,
                "pressure {pressure:.1} counts was not demonstrated at that place: the \
                 demonstrations pressed it with {:.1} to {:.1} counts",
                range[0], range[1]
            ),
        }
    }
}

impl std::error::Error for PlaceError {}

/// A place the map resolved: where, at what pressure, and the latent state felt there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Resolved {
    /// The latent state.
    pub latent: Latent,
    /// The pressure used (the one asked, or the typical one there) (counts).
    pub pressure: f64,
    /// The pressures demonstrated there (counts).
    pub range: [f64; 2],
}

/// The four corners of a cell and their bilinear weights.
#[derive(Debug, Clone, Copy)]
struct Cell {
    nodes: [usize; 4],
    weights: [f64; 4],
}

impl PlaceMap {
    /// Fractional grid coordinates of `(u, v)`; `None` outside the grid.
    fn grid(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        let fu = (u - self.u[0]) / (self.u[1] - self.u[0]) * (self.nu - 1) as f64;
        let fv = (v - self.v[0]) / (self.v[1] - self.v[0]) * (self.nv - 1) as f64;
        let eps = 1e-9;
        let inside = |f: f64, n: usize| f >= -eps && f <= (n - 1) as f64 + eps;
        (inside(fu, self.nu) && inside(fv, self.nv)).then_some((fu, fv))
    }

    /// The cell holding fractional grid coordinates `(fu, fv)` (clamped to the grid).
    fn cell(&self, fu: f64, fv: f64) -> Cell {
        let fu = fu.clamp(0.0, (self.nu - 1) as f64);
        let fv = fv.clamp(0.0, (self.nv - 1) as f64);
        // Truncation of a clamped non-negative value: the node below.
        let i = (fu.floor() as usize).min(self.nu - 2);
        let j = (fv.floor() as usize).min(self.nv - 2);
        let (s, t) = (fu - i as f64, fv - j as f64);
        let n = |a: usize, b: usize| a * self.nv + b;
        Cell {
            nodes: [n(i, j), n(i + 1, j), n(i, j + 1), n(i + 1, j + 1)],
            weights: [(1.0 - s) * (1.0 - t), s * (1.0 - t), (1.0 - s) * t, s * t],
        }
    }

    /// The latent state of cell `c` at pressure `p`.
    fn latent_in(&self, c: &Cell, p: f64) -> Latent {
        let mut z = Latent::zeros();
        for (&k, &w) in c.nodes.iter().zip(&c.weights) {
            for d in 0..LATENT_DIM {
                z[d] += w * (self.latent[k][d] + self.slope[k][d] * (p - self.pressure_ref));
            }
        }
        z
    }

    /// The latent state felt at place `(u, v)` (m, rad) pressed with `pressure` counts, or with
    /// the pressure typical of the demonstrations there when `None`.
    ///
    /// # Errors
    ///
    /// [`PlaceError`]: not finite, not demonstrated (with the ranges), a pressure outside the
    /// demonstrated one there (with its range).
    pub fn latent_at(&self, u: f64, v: f64, pressure: Option<f64>) -> Result<Resolved, PlaceError> {
        if !(u.is_finite() && v.is_finite() && pressure.is_none_or(f64::is_finite)) {
            return Err(PlaceError::NotFinite);
        }
        let not_demonstrated = |inside| PlaceError::NotDemonstrated {
            u,
            v,
            u_range: self.u,
            v_range: self.v,
            inside,
        };
        let (fu, fv) = self.grid(u, v).ok_or_else(|| not_demonstrated(false))?;
        let c = self.cell(fu, fv);
        if !c.nodes.iter().all(|&k| self.supported[k]) {
            return Err(not_demonstrated(true));
        }
        let mut band = [0.0; 3];
        for (&k, &w) in c.nodes.iter().zip(&c.weights) {
            for (b, p) in band.iter_mut().zip(&self.pressure[k]) {
                *b += w * p;
            }
        }
        let range = [band[0], band[2]];
        let p = pressure.unwrap_or(band[1]);
        if p < range[0] || p > range[1] {
            return Err(PlaceError::Pressure { pressure: p, range });
        }
        Ok(Resolved {
            latent: self.latent_in(&c, p),
            pressure: p,
            range,
        })
    }

    /// The place `(u, v)` (m, rad) whose latent state at pressure `p` is nearest `z`, and that
    /// distance; `None` when no node is supported or the inputs are not finite.
    pub fn place_of(&self, z: &Latent, p: f64) -> Option<([f64; 2], f64)> {
        if !(z.iter().all(|x| x.is_finite()) && p.is_finite()) {
            return None;
        }
        // The nearest supported node first.
        let mut best: Option<(usize, f64)> = None;
        for k in 0..self.latent.len() {
            if !self.supported[k] {
                continue;
            }
            let mut d2 = 0.0;
            for d in 0..LATENT_DIM {
                let e = self.latent[k][d] + self.slope[k][d] * (p - self.pressure_ref) - z[d];
                d2 += e * e;
            }
            if best.is_none_or(|(_, b)| d2 < b) {
                best = Some((k, d2));
            }
        }
        let (k, _) = best?;
        let (mut fu, mut fv) = ((k / self.nv) as f64, (k % self.nv) as f64);
        let residual = |fu: f64, fv: f64| self.latent_in(&self.cell(fu, fv), p) - z;
        // Gauss-Newton on the bilinear map, with central differences (the map is piecewise
        // bilinear: a few steps converge inside a cell).
        let h = 1e-4;
        for _ in 0..12 {
            let r = residual(fu, fv);
            let ju = (residual(fu + h, fv) - residual(fu - h, fv)) / (2.0 * h);
            let jv = (residual(fu, fv + h) - residual(fu, fv - h)) / (2.0 * h);
            let (a, b, c) = (ju.dot(&ju), ju.dot(&jv), jv.dot(&jv));
            let (gu, gv) = (ju.dot(&r), jv.dot(&r));
            let det = a * c - b * b;
            if !(det.is_finite() && det > 1e-300) {
                break;
            }
            // At most a cell per step, so that a poor start does not leap across the grid.
            let du = ((-c * gu + b * gv) / det).clamp(-1.0, 1.0);
            let dv = ((b * gu - a * gv) / det).clamp(-1.0, 1.0);
            fu = (fu + du).clamp(0.0, (self.nu - 1) as f64);
            fv = (fv + dv).clamp(0.0, (self.nv - 1) as f64);
            if du.abs() < 1e-9 && dv.abs() < 1e-9 {
                break;
            }
        }
        let u = self.u[0] + fu / (self.nu - 1) as f64 * (self.u[1] - self.u[0]);
        let v = self.v[0] + fv / (self.nv - 1) as f64 * (self.v[1] - self.v[0]);
        Some(([u, v], residual(fu, fv).norm()))
    }

    /// Check the map's shape and numbers; the error names what is wrong.
    ///
    /// # Errors
    ///
    /// A message naming the first problem.
    pub fn validate(&self) -> Result<(), String> {
        let n = self.nu * self.nv;
        if !(2..=MAX_NODES).contains(&self.nu) || !(2..=MAX_NODES).contains(&self.nv) {
            return Err(format!(
                "a {} x {} grid; each side must have 2 to {MAX_NODES} nodes",
                self.nu, self.nv
            ));
        }
        if [
            self.latent.len(),
            self.slope.len(),
            self.pressure.len(),
            self.supported.len(),
        ] != [n; 4]
        {
            return Err(format!("the tables do not all have {n} nodes"));
        }
        let ordered = |r: [f64; 2]| r[0].is_finite() && r[1].is_finite() && r[0] < r[1];
        if !ordered(self.u) || !ordered(self.v) {
            return Err(format!(
                "the grid's ranges must be finite and increasing (u {:?}, v {:?})",
                self.u, self.v
            ));
        }
        if !self.pressure_ref.is_finite() {
            return Err("the reference pressure is not finite".into());
        }
        if !self.supported.iter().any(|s| *s) {
            return Err("no node is supported".into());
        }
        for k in (0..n).filter(|&k| self.supported[k]) {
            let p = self.pressure[k];
            let finite = self.latent[k]
                .iter()
                .chain(&self.slope[k])
                .chain(&p)
                .all(|x| x.is_finite());
            if !(finite && p[0] <= p[1] && p[1] <= p[2]) {
                return Err(format!(
                    "node {k}: not finite, or its pressures {p:?} are not lowest <= typical <= highest"
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A map whose latent state is `(u in mm, v in rad * 10, p / 100)`, supported everywhere
    /// but node (0, 0), with pressures 50 to 250.
    fn plane() -> PlaceMap {
        let (nu, nv) = (5, 4);
        let (u, v) = ([-0.01, 0.01], [-0.5, 0.5]);
        let mut latent = Vec::new();
        for i in 0..nu {
            for j in 0..nv {
                let uu = u[0] + (u[1] - u[0]) * i as f64 / (nu - 1) as f64;
                let vv = v[0] + (v[1] - v[0]) * j as f64 / (nv - 1) as f64;
                latent.push([uu * 1e3, vv * 10.0, 1.0]);
            }
        }
        let n = nu * nv;
        let mut supported = vec![true; n];
        supported[0] = false;
        PlaceMap {
            sensor: "test".into(),
            u,
            v,
            nu,
            nv,
            pressure_ref: 100.0,
            latent,
            slope: vec![[0.0, 0.0, 0.01]; n],
            pressure: vec![[50.0, 150.0, 250.0]; n],
            supported,
            source: String::new(),
        }
    }

    #[test]
    fn a_place_maps_to_its_latent_state_and_back() {
        let m = plane();
        m.validate().expect("valid");
        let r = m.latent_at(0.004, 0.1, Some(200.0)).expect("reachable");
        assert!(
            (r.latent - Latent::new(4.0, 1.0, 2.0)).norm() < 1e-12,
            "{r:?}"
        );
        assert_eq!(r.range, [50.0, 250.0]);
        let typical = m.latent_at(0.004, 0.1, None).expect("reachable");
        assert_eq!(typical.pressure, 150.0);
        let ([u, v], d) = m.place_of(&r.latent, 200.0).expect("found");
        assert!(
            (u - 0.004).abs() < 1e-9 && (v - 0.1).abs() < 1e-9 && d < 1e-9,
            "{u} {v} {d}"
        );
    }

    #[test]
    fn unreachable_places_and_pressures_are_refused_with_the_range() {
        let m = plane();
        let e = m.latent_at(0.02, 0.0, None).expect_err("beyond the grid");
        assert!(
            e.to_string().contains("outside the demonstrated places"),
            "{e}"
        );
        assert!(e.to_string().contains("-10.0 to 10.0 mm"), "{e}");
        // The cell at node (0, 0), which no demonstration reached.
        let e = m.latent_at(-0.0095, -0.45, None).expect_err("a gap");
        assert!(
            e.to_string().contains("between the demonstrated places"),
            "{e}"
        );
        let e = m.latent_at(0.0, 0.0, Some(300.0)).expect_err("too hard");
        assert_eq!(
            e,
            PlaceError::Pressure {
                pressure: 300.0,
                range: [50.0, 250.0]
            }
        );
        assert_eq!(m.latent_at(f64::NAN, 0.0, None), Err(PlaceError::NotFinite));
    }

    #[test]
    fn bad_maps_are_refused() {
        let mut m = plane();
        m.nu = 1;
        assert!(m.validate().is_err());
        let mut m = plane();
        m.pressure[3] = [100.0, 50.0, 200.0];
        assert!(m.validate().expect_err("bad").contains("node 3"));
        let mut m = plane();
        m.u = [0.01, -0.01];
        assert!(m.validate().is_err());
    }
}
