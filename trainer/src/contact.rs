//! Contact points estimated from electrode values, as a BioTac user estimates them (DESIGN.md §4),
//! for the geodesic distances of [`crate::geodesic`].
//!
//! The estimate of one sample is the centroid of the electrode positions weighted by the squared
//! tared electrode values, projected onto the outer skin: the nearest point of the skin's point
//! cloud. Contact lowers the readings, so the tared values are negative in contact; squaring
//! makes the weights positive and lets the electrodes nearest the contact dominate. The
//! simulator's ground truth is never used: a real sensor has none.
//!
//! The trainer does not know the skin, so the recording carries it: `tactile-sim demos` and
//! `tactile-train record --sensor FILE` write the header keys [`KEY_GEOMETRY`],
//! [`KEY_ELECTRODES`] and [`KEY_POINTS`] (finger frame, metres; [`tactile_sensor::header`]),
//! which [`SkinModel::from_header`] reads back.
//!
//! Accuracy: on the simulator's BioTac the weighted centroid is 1.17 mm from the true contact on
//! average (3.7 mm at worst, at the edges of the electrode array; `hil_sim/README.md`), and the
//! projection onto the point cloud adds at most half a cell diagonal of its 0.5 mm spacing.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use tactile_core::N_ELECTRODES;
use tactile_recording::Header;

use crate::preprocess::Sample;

pub use tactile_sensor::header::{
    COORDINATES as KEY_COORDINATES, ELECTRODES as KEY_ELECTRODES, GEOMETRY as KEY_GEOMETRY,
    POINTS as KEY_POINTS,
};

/// Why a recording's header gives no [`SkinModel`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ContactError {
    /// A sensor-geometry key is not in the header.
    #[error(
        "the recording (producer {producer:?}) has no header key `{key}`: it carries no \
         sensor description (a live recording made without `--sensor`, or one made before \
         recordings carried the skin). Contact points need the electrode positions and the skin \
         surface: record live demonstrations with `tactile-train record --sensor \
         sensors/NAME.toml --out FILE.mcap` (sensors/README.md describes the file), or the \
         simulator's with `tactile-sim demos --out FILE.mcap`"
    )]
    MissingKey {
        /// The missing key.
        key: &'static str,
        /// The header's producer (empty when unknown).
        producer: String,
    },
    /// A key's value is not the JSON it should be.
    #[error(
        "header key `{key}` is not a JSON array of [x, y, z] numbers (finger frame, m): {message}"
    )]
    BadJson {
        /// The key.
        key: &'static str,
        /// serde_json's message.
        message: String,
    },
    /// Not one position per electrode.
    #[error(
        "header key `{KEY_ELECTRODES}` holds {found} electrode positions; the sensor has \
         {N_ELECTRODES}"
    )]
    ElectrodeCount {
        /// Positions found.
        found: usize,
    },
    /// The skin coordinates table does not parse or does not match the points.
    #[error(
        "header key `{KEY_COORDINATES}` is not a JSON array of [u, v] pairs (or null), one per \
         skin point: {message}"
    )]
    BadCoordinates {
        /// What is wrong.
        message: String,
    },
    /// No skin points at all.
    #[error(
        "header key `{KEY_POINTS}` holds no skin points; the contact points cannot be projected \
         onto the skin"
    )]
    NoPoints,
    /// A coordinate is NaN or infinite.
    #[error("header key `{key}`: entry {index} {point:?} is not finite")]
    NonFinite {
        /// The key.
        key: &'static str,
        /// 0-based index of the entry.
        index: usize,
        /// The entry.
        point: [f64; 3],
    },
}

/// The sensor geometry a recording carries: electrode positions and the outer skin's points,
/// with a k-d tree of the points for the projection.
#[derive(Debug, Clone)]
pub struct SkinModel {
    geometry: String,
    electrodes: [[f64; 3]; N_ELECTRODES],
    points: Vec<[f64; 3]>,
    /// Each point's skin coordinates `(u, v)` (header [`KEY_COORDINATES`]), when the
    /// recording carries them.
    coordinates: Option<Vec<Option<[f64; 2]>>>,
    tree: ImmutableKdTree<f64, 3>,
}

impl SkinModel {
    /// The skin of the recording whose header is `header` (keys [`KEY_GEOMETRY`],
    /// [`KEY_ELECTRODES`], [`KEY_POINTS`]).
    ///
    /// # Errors
    ///
    /// [`ContactError::MissingKey`] when a key is absent, [`ContactError::BadJson`] when a value
    /// does not parse, and the errors of [`SkinModel::new`].
    pub fn from_header(header: &Header) -> Result<Self, ContactError> {
        let get = |key: &'static str| {
            header
                .extra
                .get(key)
                .ok_or_else(|| ContactError::MissingKey {
                    key,
                    producer: header.producer.clone(),
                })
        };
        let parse = |key: &'static str| -> Result<Vec<[f64; 3]>, ContactError> {
            serde_json::from_str(get(key)?).map_err(|e| ContactError::BadJson {
                key,
                message: e.to_string(),
            })
        };
        let geometry = get(KEY_GEOMETRY)?.clone();
        let electrodes = parse(KEY_ELECTRODES)?;
        let points = parse(KEY_POINTS)?;
        let mut skin = Self::new(geometry, &electrodes, points)?;
        if let Some(text) = header.extra.get(KEY_COORDINATES) {
            let coordinates: Vec<Option<[f64; 2]>> =
                serde_json::from_str(text).map_err(|e| ContactError::BadCoordinates {
                    message: e.to_string(),
                })?;
            if coordinates.len() != skin.points.len() {
                return Err(ContactError::BadCoordinates {
                    message: format!(
                        "{} entries for {} skin points",
                        coordinates.len(),
                        skin.points.len()
                    ),
                });
            }
            skin.coordinates = Some(coordinates);
        }
        Ok(skin)
    }

    /// A skin from its parts: the geometry's name, [`N_ELECTRODES`] electrode positions in
    /// electrode order and the outer surface's points (finger frame, m).
    ///
    /// # Errors
    ///
    /// [`ContactError::ElectrodeCount`] unless there are [`N_ELECTRODES`] electrodes,
    /// [`ContactError::NoPoints`] for an empty surface, [`ContactError::NonFinite`] for a NaN or
    /// infinite coordinate.
    pub fn new(
        geometry: String,
        electrodes: &[[f64; 3]],
        points: Vec<[f64; 3]>,
    ) -> Result<Self, ContactError> {
        let electrodes: [[f64; 3]; N_ELECTRODES] =
            electrodes
                .try_into()
                .map_err(|_| ContactError::ElectrodeCount {
                    found: electrodes.len(),
                })?;
        if points.is_empty() {
            return Err(ContactError::NoPoints);
        }
        for (key, list) in [(KEY_ELECTRODES, &electrodes[..]), (KEY_POINTS, &points[..])] {
            if let Some(index) = list.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
                return Err(ContactError::NonFinite {
                    key,
                    index,
                    point: list[index],
                });
            }
        }
        let tree = ImmutableKdTree::new_from_slice(&points);
        Ok(Self {
            geometry,
            electrodes,
            points,
            coordinates: None,
            tree,
        })
    }

    /// The geometry's name, as the header gives it.
    pub fn geometry(&self) -> &str {
        &self.geometry
    }

    /// The electrode positions (finger frame, m), in electrode order.
    pub fn electrodes(&self) -> &[[f64; 3]; N_ELECTRODES] {
        &self.electrodes
    }

    /// The outer skin's points (finger frame, m).
    pub fn points(&self) -> &[[f64; 3]] {
        &self.points
    }

    /// The centroid of the electrode positions weighted by the squared `tared` values, before
    /// the projection; `None` when every weight is zero or their sum is not finite (a NaN or
    /// infinite value).
    pub fn centroid(&self, tared: &[f64; N_ELECTRODES]) -> Option<[f64; 3]> {
        let mut sum = [0.0; 3];
        let mut total = 0.0;
        for (e, t) in self.electrodes.iter().zip(tared) {
            let w = t * t;
            for (s, c) in sum.iter_mut().zip(e) {
                *s += w * c;
            }
            total += w;
        }
        if !(total.is_finite() && total > 0.0) {
            return None;
        }
        Some(sum.map(|s| s / total))
    }

    /// The skin point nearest to `p`.
    pub fn project(&self, p: &[f64; 3]) -> [f64; 3] {
        self.points.get(self.nearest(p)).copied().unwrap_or(*p)
    }

    /// The index of the skin point nearest to `p`.
    fn nearest(&self, p: &[f64; 3]) -> usize {
        // The tree holds exactly the indices of `points`, which is not empty.
        usize::try_from(self.tree.nearest_one::<SquaredEuclidean>(p).item).unwrap_or(0)
    }

    /// The skin coordinates `(u, v)` of the skin point nearest to `p` (finger frame, m); `None`
    /// without coordinates, or where that point has none.
    pub fn coordinates_near(&self, p: &[f64; 3]) -> Option<[f64; 2]> {
        self.coordinates
            .as_ref()?
            .get(self.nearest(p))
            .copied()
            .flatten()
    }

    /// Whether the recording gave the points' skin coordinates.
    pub fn has_coordinates(&self) -> bool {
        self.coordinates.is_some()
    }

    /// The contact point estimated from one sample's tared electrode values (counts): the
    /// [`SkinModel::centroid`] projected onto the skin ([`SkinModel::project`]); `None` when
    /// every weight is zero or not finite.
    pub fn estimate(&self, tared: &[f64; N_ELECTRODES]) -> Option<[f64; 3]> {
        self.centroid(tared).map(|c| self.project(&c))
    }

    /// [`SkinModel::estimate`] of every sample, from its [`Sample::reading`] (tared, filtered
    /// counts), in order. Off-contact samples get an estimate too (from noise, meaningless):
    /// callers keep those with a [`Sample::segment`].
    pub fn estimate_all(&self, samples: &[Sample]) -> Vec<Option<[f64; 3]>> {
        samples.iter().map(|s| self.estimate(&s.reading)).collect()
    }
}
