//! Tactile sensors described by files: a TOML description (name, electrodes, count range, which
//! part of the mesh is skin) beside a closed triangle mesh of the sensor's outer surface (STL),
//! read and checked with errors that name the file, line and key; the skin sampled into surface
//! points; and the recording header entries that carry a sensor to the trainer.
//!
//! The format is specified in `sensors/README.md`; `sensors/` ships the BioTac, the dome and the
//! pad. All lengths in a sensor file and its mesh are millimetres (the unit of CAD exports and
//! of the published BioTac electrode table); everything this crate returns is in metres, in the
//! finger frame (`+x` toward the fingertip, the sensing side toward `-z`).
// Functions stay under 80 lines or say why; tests may read as one long scenario.
#![cfg_attr(not(test), warn(clippy::too_many_lines))]

pub mod coordinates;
pub mod header;
pub mod mesh;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tactile_config::{Check, ConfigError, ErrorKind};
use tactile_core::N_ELECTRODES;

pub use coordinates::{Chart, Place};
pub use mesh::{Mesh, MeshError, SurfaceSample};

/// The format version this crate reads (`format = 1`).
pub const FORMAT: u32 = 1;
/// Metres per unit of every length in a sensor file and its mesh (millimetres).
pub const METRES_PER_UNIT: f64 = 1e-3;
/// Spacing of the surface points sampled from the skin (m): the simulator's and the trainer's
/// point cloud.
pub const POINT_SPACING: f64 = 0.0005;
/// Electrodes lie under the skin at most this many skin thicknesses deep (their distance to the
/// outer surface).
pub const MAX_DEPTH_IN_THICKNESSES: f64 = 2.0;

/// One electrode (taxel): where it sits and which way it faces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Electrode {
    /// Position (finger frame, m).
    pub position: Vector3<f64>,
    /// Outward unit normal.
    pub normal: Vector3<f64>,
}

/// A checked sensor description with its mesh.
#[derive(Debug, Clone)]
pub struct Sensor {
    /// Short name (`biotac`): what recordings and models call the sensor.
    pub name: String,
    /// One line on what it is.
    pub description: String,
    /// Where its numbers come from.
    pub source: String,
    /// Smallest and largest raw count an electrode reports.
    pub counts: [u16; 2],
    /// Thickness of the compliant skin over the electrodes (m).
    pub thickness: f64,
    /// The electrodes in wire order (electrode 1 first).
    pub electrodes: [Electrode; N_ELECTRODES],
    /// How places on the skin are named, and the ranges they may have.
    pub coordinates: Coordinates,
    /// What a demonstrator sweeps on this skin (the simulator's needs it); `None` when the file
    /// has no `[demonstrations]`.
    pub demonstrations: Option<Demonstrations>,
    /// The outer surface, skin and the rest.
    pub mesh: Mesh,
    /// Which faces of the mesh are skin.
    pub skin: Vec<bool>,
    /// Which faces are the rigid nail (skin that presses on no electrode); none when the file
    /// has no `[nail]`.
    pub nail: Vec<bool>,
    /// The description file's text, as read.
    pub text: String,
    /// SHA-256 of the description and the mesh (hex, first 16 digits): two recordings of the
    /// same sensor file carry the same one.
    pub fingerprint: String,
    /// The description file.
    pub path: PathBuf,
}

/// The skin coordinates of a sensor ([`coordinates`]): the chart and the ranges of `u` (m) and
/// `v` (rad) a place may have.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coordinates {
    /// Meridian or planar.
    pub chart: Chart,
    /// Smallest and largest `u` (m).
    pub u: [f64; 2],
    /// Smallest and largest `v` (rad).
    pub v: [f64; 2],
}

/// The demonstrations of a skin, in its coordinates: rotation demonstrations stand at stations
/// along `u` and sweep `v`, translation ones stand across `v` and sweep `u`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Demonstrations {
    /// Rotation: the stations along `u` (m).
    pub rotation_u: [f64; 2],
    /// Rotation: the sweep across `v` (rad).
    pub rotation_v: [f64; 2],
    /// Translation: the stations across `v` (rad).
    pub translation_v: [f64; 2],
    /// Translation: the sweep along `u` (m).
    pub translation_u: [f64; 2],
    /// Nominal sweep speed of a rotation (rad/s).
    pub rotation_speed: f64,
    /// Nominal sweep speed of a translation (m/s).
    pub translation_speed: f64,
}

impl From<&DemonstrationsToml> for Demonstrations {
    fn from(d: &DemonstrationsToml) -> Self {
        Self {
            rotation_u: d.rotation_u.map(|x| x * METRES_PER_UNIT),
            rotation_v: d.rotation_v.map(f64::to_radians),
            translation_v: d.translation_v.map(f64::to_radians),
            translation_u: d.translation_u.map(|x| x * METRES_PER_UNIT),
            rotation_speed: d.rotation_speed.to_radians(),
            translation_speed: d.translation_speed * METRES_PER_UNIT,
        }
    }
}

impl From<&CoordinatesToml> for Coordinates {
    fn from(c: &CoordinatesToml) -> Self {
        Self {
            chart: match c.kind {
                ChartToml::Meridian => Chart::Meridian,
                ChartToml::Planar => Chart::Planar,
            },
            u: c.u.map(|x| x * METRES_PER_UNIT),
            v: c.v.map(f64::to_radians),
        }
    }
}

/// A place outside the skin or its coordinates' ranges.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct PlaceError(pub String);

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
struct FileToml {
    format: u32,
    name: String,
    #[serde(default)]
    description: String,
    #[serde(default)]
    source: String,
    mesh: String,
    counts: CountsToml,
    skin: RegionToml,
    nail: Option<RegionToml>,
    coordinates: CoordinatesToml,
    demonstrations: Option<DemonstrationsToml>,
    electrodes: BTreeMap<String, ElectrodeToml>,
}

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
struct DemonstrationsToml {
    rotation_u: [f64; 2],
    rotation_v: [f64; 2],
    translation_v: [f64; 2],
    translation_u: [f64; 2],
    #[schemars(range(max = 1000.0), extend("exclusiveMinimum" = 0.0, "unit" = "degrees/s"))]
    rotation_speed: f64,
    #[schemars(range(max = 1000.0), extend("exclusiveMinimum" = 0.0, "unit" = "mm/s"))]
    translation_speed: f64,
}

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields, rename_all = "lowercase")]
enum ChartToml {
    Meridian,
    Planar,
}

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
struct CoordinatesToml {
    kind: ChartToml,
    #[schemars(inner(range(min = -1000.0, max = 1000.0)), extend("unit" = "mm"))]
    u: [f64; 2],
    #[schemars(inner(range(min = -360.0, max = 360.0)), extend("unit" = "degrees"))]
    v: [f64; 2],
}

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
struct CountsToml {
    min: u16,
    max: u16,
}

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
struct RegionToml {
    axis: [f64; 3],
    #[schemars(range(max = 180.0), extend("exclusiveMinimum" = 0.0, "unit" = "degrees"))]
    within_deg: f64,
    #[schemars(range(max = 20.0), extend("exclusiveMinimum" = 0.0, "unit" = "mm"))]
    thickness: Option<f64>,
}

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
struct ElectrodeToml {
    #[schemars(inner(range(min = -1000.0, max = 1000.0)), extend("unit" = "mm"))]
    position: [f64; 3],
    normal: [f64; 3],
}

/// The `[coordinates]` and `[demonstrations]` ranges.
fn check_places(f: &FileToml, c: &mut Check) {
    for (key, r) in [
        ("coordinates.u", f.coordinates.u),
        ("coordinates.v", f.coordinates.v),
    ] {
        c.require(
            key,
            r[0] < r[1],
            format!("{r:?}"),
            "[min, max] with min < max",
        );
    }
    if let Some(d) = &f.demonstrations {
        let (u, v) = (f.coordinates.u, f.coordinates.v);
        for (key, r, within, unit) in [
            ("demonstrations.rotation_u", d.rotation_u, u, "mm"),
            ("demonstrations.rotation_v", d.rotation_v, v, "degrees"),
            (
                "demonstrations.translation_v",
                d.translation_v,
                v,
                "degrees",
            ),
            ("demonstrations.translation_u", d.translation_u, u, "mm"),
        ] {
            c.require(
                key,
                r.iter().all(|x| x.is_finite())
                    && r[0] < r[1]
                    && r[0] >= within[0]
                    && r[1] <= within[1],
                format!("{r:?}"),
                format!("[min, max] with min < max inside the coordinates' {within:?} ({unit})"),
            );
        }
    }
}

fn check_file(f: &FileToml, c: &mut Check) {
    c.require("format", f.format == FORMAT, f.format, FORMAT);
    let name_ok = !f.name.is_empty()
        && f.name.len() <= 32
        && f.name
            .chars()
            .all(|ch| ch.is_ascii_lowercase() || ch.is_ascii_digit() || ch == '-' || ch == '_');
    c.require(
        "name",
        name_ok,
        &f.name,
        "1 to 32 characters from a-z 0-9 - _",
    );
    c.require(
        "counts.max",
        f.counts.min < f.counts.max,
        f.counts.max,
        format!("more than counts.min = {}", f.counts.min),
    );
    for (key, r) in [("skin", Some(&f.skin)), ("nail", f.nail.as_ref())] {
        let Some(r) = r else { continue };
        let n = r.axis.iter().map(|x| x * x).sum::<f64>().sqrt();
        c.require(
            &format!("{key}.axis"),
            r.axis.iter().all(|x| x.is_finite()) && n > 1e-9,
            format!("{:?}", r.axis),
            "a non-zero direction [x, y, z] (finger frame)",
        );
    }
    check_places(f, c);
    c.require(
        "skin.thickness",
        f.skin.thickness.is_some(),
        "(none)",
        "0 < value <= 20 (mm)",
    );
    c.require(
        "nail.thickness",
        f.nail.as_ref().is_none_or(|n| n.thickness.is_none()),
        "a value",
        "no thickness (the nail is rigid)",
    );
    for (id, e) in &f.electrodes {
        let n = e.normal.iter().map(|x| x * x).sum::<f64>().sqrt();
        c.require(
            &format!("electrodes.{id}.normal"),
            e.normal.iter().all(|x| x.is_finite()) && n > 1e-9,
            format!("{:?}", e.normal),
            "a non-zero direction [x, y, z]",
        );
    }
}

impl Sensor {
    /// Read and check the sensor description at `path` and the mesh it names (relative to the
    /// description's directory).
    ///
    /// # Errors
    ///
    /// A [`ConfigError`] naming the file, line and key: unreadable files, TOML errors and
    /// unknown keys, values out of range, a missing or unknown electrode, a mesh that is not
    /// closed STL or encloses nothing, a skin of no area, an electrode far from the skin.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            kind: ErrorKind::Io,
            origin: origin.clone(),
            line: 0,
            column: 0,
            key: None,
            message: format!(
                "cannot read the sensor description ({e}); sensors/ has the shipped ones \
                 (biotac.toml, dome.toml, pad.toml)"
            ),
        })?;
        let file: FileToml = tactile_config::parse_document(&text, &origin, check_file)?;
        let at = |key: &str, message: String| {
            ConfigError::at_key(&text, &origin, key, ErrorKind::Invalid, message)
        };
        let electrodes = electrodes(&file.electrodes).map_err(|(key, m)| at(&key, m))?;
        let mesh_path = path.parent().unwrap_or(Path::new(".")).join(&file.mesh);
        let mesh_bytes = std::fs::read(&mesh_path).map_err(|e| {
            at(
                "mesh",
                format!(
                    "cannot read the mesh {} ({e}); `mesh` is a path relative to the description",
                    mesh_path.display()
                ),
            )
        })?;
        let mesh = Mesh::read_stl(&mesh_bytes, METRES_PER_UNIT)
            .map_err(|e| at("mesh", format!("mesh {}: {e}", mesh_path.display())))?;
        let region = |r: &RegionToml, strict: bool| {
            let axis = Vector3::from(r.axis).normalize();
            mesh.faces_facing(&axis, r.within_deg.to_radians(), strict)
        };
        let skin = region(&file.skin, false);
        let skin_area: f64 = (0..skin.len())
            .filter(|&f| skin[f])
            .map(|f| mesh.face_area(f))
            .sum();
        if skin_area <= 1e-8 {
            return Err(at(
                "skin",
                format!(
                    "no face of the mesh faces within {} degrees of {:?}: the skin has no area \
                     ({:.4} mm^2); point `axis` at the sensing side",
                    file.skin.within_deg,
                    file.skin.axis,
                    skin_area * 1e6
                ),
            ));
        }
        let nail = match &file.nail {
            Some(r) => region(r, true)
                .iter()
                .zip(&skin)
                .map(|(n, s)| *n && *s)
                .collect(),
            None => vec![false; skin.len()],
        };
        // `check_file` refused a missing thickness.
        let thickness = file.skin.thickness.unwrap_or(0.0) * METRES_PER_UNIT;
        check_depths(&mesh, &skin, &electrodes, thickness).map_err(|(key, m)| at(&key, m))?;
        let mut hash = Sha256::new();
        hash.update(text.as_bytes());
        hash.update(&mesh_bytes);
        let fingerprint = hex::encode(&hash.finalize()[..8]);
        Ok(Self {
            coordinates: Coordinates::from(&file.coordinates),
            demonstrations: file.demonstrations.as_ref().map(Demonstrations::from),
            name: file.name,
            description: file.description,
            source: file.source,
            counts: [file.counts.min, file.counts.max],
            thickness,
            electrodes,
            mesh,
            skin,
            nail,
            text,
            fingerprint,
            path: path.to_owned(),
        })
    }

    /// The skin sampled every [`POINT_SPACING`] (m): the surface points of the simulator and
    /// the trainer, with whether each lies on the nail.
    pub fn surface(&self) -> Vec<(SurfaceSample, bool)> {
        self.mesh
            .sample(&self.skin, POINT_SPACING)
            .into_iter()
            .map(|s| (s, self.nail[s.face as usize]))
            .collect()
    }

    /// The place at skin coordinates `(u, v)` (m, rad; [`coordinates`]).
    ///
    /// # Errors
    ///
    /// A coordinate outside the file's ranges, or a place off the skin, with the ranges.
    pub fn place(&self, u: f64, v: f64) -> Result<Place, PlaceError> {
        let c = &self.coordinates;
        let range = || {
            format!(
                "u {:.1} to {:.1} mm, v {:.1} to {:.1} degrees",
                c.u[0] * 1e3,
                c.u[1] * 1e3,
                c.v[0].to_degrees(),
                c.v[1].to_degrees()
            )
        };
        // The file's ranges are decimals (mm, degrees): allow their last bit.
        let inside = |x: f64, r: [f64; 2]| x.is_finite() && x >= r[0] - 1e-12 && x <= r[1] + 1e-12;
        if !inside(u, c.u) || !inside(v, c.v) {
            return Err(PlaceError(format!(
                "(u, v) = ({:.2} mm, {:.2} degrees) is outside the {} skin's coordinates ({})",
                u * 1e3,
                v.to_degrees(),
                self.name,
                range()
            )));
        }
        let place = match c.chart {
            Chart::Meridian => coordinates::meridian_place(&self.mesh, &self.skin, u, v),
            Chart::Planar => coordinates::planar_place(&self.mesh, &self.skin, u, v),
        };
        place.ok_or_else(|| {
            PlaceError(format!(
                "(u, v) = ({:.2} mm, {:.2} degrees) is off the {} skin (its coordinates: {})",
                u * 1e3,
                v.to_degrees(),
                self.name,
                range()
            ))
        })
    }

    /// The skin coordinates of skin point `p` (m): `u` and, on a meridian chart, `v` (a planar
    /// chart's `v` is the finger's yaw, which a point does not tell); `None` when `p` is not
    /// near the skin's coordinates.
    pub fn coordinates_of(&self, p: &Vector3<f64>) -> Option<(f64, Option<f64>)> {
        match self.coordinates.chart {
            Chart::Meridian => coordinates::meridian_coordinates(&self.mesh, &self.skin, p)
                .map(|[u, v]| (u, Some(v))),
            Chart::Planar => Some((p.x, None)),
        }
    }

    /// The recording header entries of this sensor ([`header`]).
    pub fn header_entries(&self) -> Vec<(String, String)> {
        let electrodes: Vec<[f64; 3]> = self.electrodes.iter().map(|e| e.position.into()).collect();
        let points: Vec<[f64; 3]> = self
            .surface()
            .iter()
            .map(|(s, _)| s.position.into())
            .collect();
        let coordinates: Option<Vec<Option<[f64; 2]>>> =
            (self.coordinates.chart == Chart::Meridian).then(|| {
                self.surface()
                    .iter()
                    .map(|(s, _)| {
                        self.coordinates_of(&s.position)
                            .and_then(|(u, v)| v.map(|v| [u, v]))
                    })
                    .collect()
            });
        let mut entries = header::entries(&self.name, &electrodes, &points, coordinates.as_deref());
        entries.push((header::DESCRIPTION.to_owned(), self.text.clone()));
        entries.push((header::FINGERPRINT.to_owned(), self.fingerprint.clone()));
        entries
    }
}

impl Sensor {
    /// Whether a recording whose header entries are `extra` is of this sensor: the same name,
    /// and the same fingerprint when the recording has one (a live recording made with
    /// `--sensor`), else the same electrode positions (a simulator recording of a built-in
    /// skin, within the header's rounding).
    ///
    /// # Errors
    ///
    /// What differs, and what to do.
    pub fn check_recording(
        &self,
        extra: &BTreeMap<String, String>,
        recording: &str,
    ) -> Result<(), String> {
        let Some(name) = extra.get(header::GEOMETRY) else {
            return Err(format!(
                "{recording} carries no sensor description; record it with `tactile-train \
                 record --sensor {}`",
                self.path.display()
            ));
        };
        if *name != self.name {
            return Err(format!(
                "{recording} is a recording of the sensor `{name}`, not of `{}` ({}); train it \
                 with that sensor's file, or record `{}` again",
                self.name,
                self.path.display(),
                self.name
            ));
        }
        if let Some(fp) = extra.get(header::FINGERPRINT) {
            if *fp != self.fingerprint {
                return Err(format!(
                    "{recording} was recorded with another version of the `{name}` sensor file \
                     (fingerprint {fp}; {} has {}): its electrodes or mesh changed since; \
                     train with the file it was recorded with, or record again",
                    self.path.display(),
                    self.fingerprint
                ));
            }
            return Ok(());
        }
        let positions: Vec<[f64; 3]> = extra
            .get(header::ELECTRODES)
            .and_then(|j| serde_json::from_str(j).ok())
            .unwrap_or_default();
        let same = positions.len() == N_ELECTRODES
            && positions
                .iter()
                .zip(&self.electrodes)
                .all(|(p, e)| (Vector3::from(*p) - e.position).norm() <= 2.0 * header::RESOLUTION);
        if same {
            Ok(())
        } else {
            Err(format!(
                "{recording} names the sensor `{name}` but its electrode positions differ from \
                 {}'s; train with the file it was recorded with",
                self.path.display()
            ))
        }
    }
}

/// Every electrode at most [`MAX_DEPTH_IN_THICKNESSES`] skin thicknesses from the skin faces
/// `skin`; the key and message of the first that is not.
fn check_depths(
    mesh: &Mesh,
    skin: &[bool],
    electrodes: &[Electrode; N_ELECTRODES],
    thickness: f64,
) -> Result<(), (String, String)> {
    let deepest = MAX_DEPTH_IN_THICKNESSES * thickness;
    for (i, e) in electrodes.iter().enumerate() {
        let d = mesh
            .closest(skin, &e.position)
            .map_or(f64::INFINITY, |(_, d)| d);
        if d > deepest {
            return Err((
                format!("electrodes.{}", i + 1),
                format!(
                    "electrode {} lies {:.2} mm from the skin; electrodes lie under it, at most \
                     {MAX_DEPTH_IN_THICKNESSES} x skin.thickness = {:.2} mm deep: check its \
                     coordinates (mm, finger frame) against the mesh's",
                    i + 1,
                    d * 1e3,
                    deepest * 1e3
                ),
            ));
        }
    }
    Ok(())
}

/// The 19 electrodes from the `[electrodes]` table, keyed `1` to `19`; the key and message of
/// what is wrong otherwise.
fn electrodes(
    table: &BTreeMap<String, ElectrodeToml>,
) -> Result<[Electrode; N_ELECTRODES], (String, String)> {
    let mut out = [Electrode {
        position: Vector3::zeros(),
        normal: -Vector3::z(),
    }; N_ELECTRODES];
    let mut seen = [false; N_ELECTRODES];
    for (id, e) in table {
        let index = id
            .parse::<usize>()
            .ok()
            .filter(|i| (1..=N_ELECTRODES).contains(i))
            .ok_or_else(|| {
                (
                    format!("electrodes.{id}"),
                    format!(
                        "`{id}` is not an electrode: the sensor has {N_ELECTRODES}, keyed 1 to \
                         {N_ELECTRODES} in wire order"
                    ),
                )
            })?;
        seen[index - 1] = true;
        let n = Vector3::from(e.normal);
        out[index - 1] = Electrode {
            position: Vector3::from(e.position) * METRES_PER_UNIT,
            normal: n / n.norm(),
        };
    }
    if let Some(missing) = seen.iter().position(|s| !s) {
        return Err((
            "electrodes".to_owned(),
            format!(
                "electrode {} is missing: the sensor has {N_ELECTRODES}, keyed 1 to \
                 {N_ELECTRODES} in wire order (found {})",
                missing + 1,
                table.len()
            ),
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests;
