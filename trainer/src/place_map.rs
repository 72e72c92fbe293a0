//! The model's place map ([`tactile_core::place`]): where on the skin each latent state is felt,
//! fitted from the demonstrations after training.
//!
//! Each in-contact sample gives a place, a pressure and a latent state: its place on the skin
//! in the sensor's skin coordinates `(u, v)` (the recording's `skin.coordinates`,
//! [`demonstrated_places`]), its pressure `p`, and the trained encoder's `z`.
//!
//! **The places come from the arm's motion, anchored by the electrodes.** The contact point
//! estimated from the electrodes alone ([`crate::contact`]) is pulled toward the middle of the
//! electrode array: a weighted centroid of the electrodes cannot leave their hull, so near the
//! ends of the skin it lags the true contact by up to 4 mm (on the simulated BioTac, estimates
//! reach u = -13 mm where the demonstrations touch down to -17). A demonstration presses one
//! spot of a fixed object and moves the finger over it, so that spot, in the base frame, is the
//! same all through one contact: it is taken as the mean over the contact of each sample's
//! estimated point carried into the base frame by the finger's pose, and each sample's place is
//! that spot carried back into the finger frame by its own pose, then projected onto the skin.
//! The motion between samples is then the arm's, exactly; what is left of the estimate is its
//! mean over the contact. (On the simulated BioTac, against the true contact: median 0.74 mm and
//! 90th percentile 1.29 mm, against 0.92 and 2.34 for the estimates: `tests/place_map.rs`.) A contact whose estimates
//! stray from that rigid path by more than [`RIGID_LIMIT`] (rms: the finger slid over the
//! object, or the object moved) keeps its estimates, and so does one without robot states.
//!
//! The
//! grid spans the demonstrated places (from the 0.5th to the 99.5th percentile of each
//! coordinate), [`NODES`] nodes a side. At each node a kernel-weighted least-squares fit, local
//! linear in `u`, `v` and `p` (Gaussian weights, [`BANDWIDTH`] cells wide), gives the latent
//! state at the reference pressure and its change with pressure; being linear in the place, it
//! bridges the gaps between the demonstrations' stations (the rotations stand about two cells
//! apart along `u`) without pulling toward them, as a kernel average would. A node is
//! supported when demonstrations lie within [`REACH`] cells of it and the fit is determined;
//! the pressures demonstrated there are the weighted 2nd, 50th and 98th percentiles of the
//! samples within two bandwidths.
//!
//! The estimated contact point is what the latent space itself was shaped by (the geodesics of
//! `L_MDS`), so a target named by place lands where the same estimate would put it; the
//! estimate's own error against the true contact (about 1 mm on the simulated BioTac,
//! `hil_sim/README.md`) is what separates the servo's end from the true place.

use nalgebra::{Matrix4, Vector4};
use tactile_core::model::Model;
use tactile_core::place::PlaceMap;
use tactile_core::{LATENT_DIM, Reading};

use crate::contact::SkinModel;
use crate::pipeline::Prepared;
use crate::preprocess::Dataset;

/// Largest rms distance (m) between a contact's estimated points and its rigid path for the
/// path to be taken as its places.
pub const RIGID_LIMIT: f64 = 0.003;

/// The places of a recording's contact points.
#[derive(Debug, Clone, Default)]
pub struct Places {
    /// The place `(u, v)` (m, rad) of each contact point; `None` where the skin point has no
    /// coordinates (or the recording carries none).
    pub places: Vec<Option<[f64; 2]>>,
    /// Contact segments whose places follow the arm's motion.
    pub rigid: usize,
    /// Contact segments.
    pub contacts: usize,
}

/// The place `(u, v)` of each of `contact_points` (sample index, estimated point): from the
/// arm's motion over its contact segment (module docs), or its estimate where that does not
/// hold.
pub fn demonstrated_places(
    skin: &SkinModel,
    dataset: &Dataset,
    contact_points: &[(usize, [f64; 3])],
) -> Places {
    use nalgebra::{Matrix3, Vector3};
    let mut places: Vec<Option<[f64; 2]>> = contact_points
        .iter()
        .map(|(_, p)| skin.coordinates_near(p))
        .collect();
    let (mut rigid, mut contacts) = (0, 0);
    if !skin.has_coordinates() {
        return Places {
            places,
            rigid,
            contacts,
        };
    }
    let pose = |i: usize| {
        dataset.samples[i]
            .pose
            .map(|(p, r)| (Vector3::from(p), Matrix3::from_row_slice(&r)))
    };
    // The contact points of each segment, in order (contact_points is in sample order).
    let mut k = 0;
    while k < contact_points.len() {
        let segment = dataset.samples[contact_points[k].0].segment;
        let end = (k..contact_points.len())
            .find(|&j| dataset.samples[contact_points[j].0].segment != segment)
            .unwrap_or(contact_points.len());
        let run = &contact_points[k..end];
        contacts += 1;
        let poses: Option<Vec<_>> = run.iter().map(|(i, _)| pose(*i)).collect();
        if let Some(poses) = poses {
            let spot = run
                .iter()
                .zip(&poses)
                .map(|((_, e), (p, r))| p + r * Vector3::from(*e))
                .sum::<Vector3<f64>>()
                / run.len() as f64;
            let path: Vec<Vector3<f64>> = poses
                .iter()
                .map(|(p, r)| r.transpose() * (spot - p))
                .collect();
            let rms = (run
                .iter()
                .zip(&path)
                .map(|((_, e), q)| (q - Vector3::from(*e)).norm_squared())
                .sum::<f64>()
                / run.len() as f64)
                .sqrt();
            if rms <= RIGID_LIMIT {
                rigid += 1;
                for (place, q) in places[k..end].iter_mut().zip(&path) {
                    *place = skin.coordinates_near(&[q.x, q.y, q.z]);
                }
            }
        }
        k = end;
    }
    Places {
        places,
        rigid,
        contacts,
    }
}

/// Grid nodes along each axis.
pub const NODES: usize = 16;
/// Standard deviation of the Gaussian weights, in grid cells.
pub const BANDWIDTH: f64 = 1.5;
/// A node is supported when some sample lies within this many cells of it (each axis).
pub const REACH: f64 = 1.5;
/// Fewest (effective) samples a supported node's fit rests on.
const MIN_EFFECTIVE: f64 = 30.0;

/// One sample's place `(u, v)` (m, rad), pressure (counts) and latent state.
#[derive(Debug, Clone, Copy)]
struct Felt {
    u: f64,
    v: f64,
    p: f64,
    z: [f64; LATENT_DIM],
}

/// The `q`-quantile (0..=1) of `values` (sorted in place).
fn quantile(values: &mut [f64], q: f64) -> f64 {
    values.sort_by(f64::total_cmp);
    let i = ((values.len() - 1) as f64 * q).round() as usize;
    values[i.min(values.len() - 1)]
}

/// The weighted `q`-quantile of `(value, weight)` pairs (sorted in place).
fn weighted_quantile(pairs: &mut [(f64, f64)], q: f64) -> f64 {
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total: f64 = pairs.iter().map(|(_, w)| w).sum();
    let mut acc = 0.0;
    for (v, w) in pairs.iter() {
        acc += w;
        if acc >= q * total {
            return *v;
        }
    }
    pairs.last().map_or(f64::NAN, |(v, _)| *v)
}

/// The place map of `model` over `prep`'s demonstrations; `None` when the recording carries
/// no skin coordinates (a planar chart, an older recording) or too few places to span a grid.
pub fn fit(model: &Model, prep: &Prepared) -> Option<PlaceMap> {
    let felt: Vec<Felt> = prep
        .contact_points
        .iter()
        .zip(&prep.places.places)
        .filter_map(|((i, _), place)| {
            let s = prep.dataset.samples.get(*i)?;
            let [u, v] = (*place)?;
            let z = model.encode(&Reading::from_column_slice(&s.reading));
            Some(Felt {
                u,
                v,
                p: s.pressure,
                z: [z.x, z.y, z.z],
            })
        })
        .collect();
    if felt.len() < 1000 {
        return None;
    }
    let range = |f: fn(&Felt) -> f64| {
        let mut x: Vec<f64> = felt.iter().map(f).collect();
        [quantile(&mut x, 0.005), quantile(&mut x, 0.995)]
    };
    let (ur, vr) = (range(|f| f.u), range(|f| f.v));
    if !(ur[1] > ur[0] && vr[1] > vr[0]) {
        return None;
    }
    let pressure_ref = quantile(&mut felt.iter().map(|f| f.p).collect::<Vec<_>>(), 0.5);
    let p_scale = {
        let mut p: Vec<f64> = felt.iter().map(|f| f.p).collect();
        (quantile(&mut p, 0.9) - quantile(&mut p, 0.1)).max(1.0)
    };
    let cell = [
        (ur[1] - ur[0]) / (NODES - 1) as f64,
        (vr[1] - vr[0]) / (NODES - 1) as f64,
    ];
    let mut map = PlaceMap {
        sensor: prep.sensor.clone(),
        u: ur,
        v: vr,
        nu: NODES,
        nv: NODES,
        pressure_ref,
        latent: vec![[0.0; 3]; NODES * NODES],
        slope: vec![[0.0; 3]; NODES * NODES],
        pressure: vec![[0.0; 3]; NODES * NODES],
        supported: vec![false; NODES * NODES],
        source: String::new(),
    };
    for i in 0..NODES {
        for j in 0..NODES {
            let node = [ur[0] + cell[0] * i as f64, vr[0] + cell[1] * j as f64];
            if let Some((latent, slope, pressure)) =
                fit_node(&felt, node, cell, pressure_ref, p_scale)
            {
                let k = i * NODES + j;
                map.latent[k] = latent;
                map.slope[k] = slope;
                map.pressure[k] = pressure;
                map.supported[k] = true;
            }
        }
    }
    let supported = map.supported.iter().filter(|s| **s).count();
    map.source = format!(
        "fitted by tactile-train {} from {} in-contact samples' places ({} of {} contacts \
         carried by the arm's motion, the rest as estimated from the electrodes): a {NODES} x \
         {NODES} grid (cells {:.2} mm x {:.2} degrees), {supported} nodes supported, local \
         linear fits with Gaussian weights of {BANDWIDTH} cells",
        env!("CARGO_PKG_VERSION"),
        felt.len(),
        prep.places.rigid,
        prep.places.contacts,
        cell[0] * 1e3,
        cell[1].to_degrees()
    );
    map.validate().ok().map(|()| map)
}

/// The fit at `node`: latent state at `pressure_ref`, its change per count, and the pressures
/// demonstrated there; `None` when too few samples lie near or the fit is not determined.
fn fit_node(
    felt: &[Felt],
    node: [f64; 2],
    cell: [f64; 2],
    pressure_ref: f64,
    p_scale: f64,
) -> Option<([f64; 3], [f64; 3], [f64; 3])> {
    let mut ata = Matrix4::<f64>::zeros();
    let mut atb = [Vector4::<f64>::zeros(); LATENT_DIM];
    let (mut sw, mut sw2) = (0.0, 0.0);
    let mut near = Vec::new();
    let mut reached = false;
    for f in felt {
        let du = (f.u - node[0]) / cell[0];
        let dv = (f.v - node[1]) / cell[1];
        reached |= du.abs() <= REACH && dv.abs() <= REACH;
        let r2 = (du * du + dv * dv) / (BANDWIDTH * BANDWIDTH);
        if r2 > 9.0 {
            continue;
        }
        let w = (-0.5 * r2).exp();
        let x = Vector4::new(1.0, du, dv, (f.p - pressure_ref) / p_scale);
        ata += x * x.transpose() * w;
        for (b, z) in atb.iter_mut().zip(&f.z) {
            *b += x * (w * z);
        }
        sw += w;
        sw2 += w * w;
        if r2 <= 4.0 {
            near.push((f.p, w));
        }
    }
    if !reached || sw2 <= 0.0 || sw * sw / sw2 < MIN_EFFECTIVE {
        return None;
    }
    let lu = ata.cholesky()?;
    let mut latent = [0.0; 3];
    let mut slope = [0.0; 3];
    for d in 0..LATENT_DIM {
        let c = lu.solve(&atb[d]);
        latent[d] = c[0];
        slope[d] = c[3] / p_scale;
    }
    let pressure = [
        weighted_quantile(&mut near, 0.02),
        weighted_quantile(&mut near, 0.5),
        weighted_quantile(&mut near, 0.98),
    ];
    let finite = latent
        .iter()
        .chain(&slope)
        .chain(&pressure)
        .all(|x| x.is_finite());
    finite.then_some((latent, slope, pressure))
}
