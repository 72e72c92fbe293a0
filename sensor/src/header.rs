//! The recording header entries that carry a sensor: what every writer of recordings (the
//! simulator's `demos`, `tactile-train record --sensor`) writes and the trainer reads back, so
//! the keys and their format are defined once, here.
//!
//! | key | value |
//! |---|---|
//! | [`GEOMETRY`] | the sensor's name (`biotac`) |
//! | [`ELECTRODES`] | JSON array of 19 `[x, y, z]` electrode positions (finger frame, m), wire order |
//! | [`POINTS`] | JSON array of `[x, y, z]` points of the outer skin (finger frame, m), at most [`MAX_POINTS`] |
//! | [`COORDINATES`] | JSON array parallel to [`POINTS`]: each point's skin coordinates `[u, v]` (m, rad; `sensors/README.md`), or `null` where it has none; absent for a planar chart, whose `v` a point does not tell |
//! | [`DESCRIPTION`] | the sensor description file's text (absent in simulator recordings of a built-in skin) |
//! | [`FINGERPRINT`] | SHA-256 of the description and its mesh, first 16 hex digits (likewise) |
//!
//! Coordinates are rounded to [`RESOLUTION`].

/// Header key of the sensor's name.
pub const GEOMETRY: &str = "skin.geometry";
/// Header key of the electrode positions.
pub const ELECTRODES: &str = "skin.electrodes";
/// Header key of the outer skin's points.
pub const POINTS: &str = "skin.points";
/// Header key of the skin points' coordinates `(u, v)`.
pub const COORDINATES: &str = "skin.coordinates";
/// Header key of the sensor description file's text.
pub const DESCRIPTION: &str = "sensor.description";
/// Header key of the sensor's fingerprint ([`crate::Sensor::fingerprint`]).
pub const FINGERPRINT: &str = "sensor.fingerprint";
/// Most surface points a header carries (about 30 bytes each), so it stays well under 1 MB.
pub const MAX_POINTS: usize = 20_000;
/// Resolution of the coordinates written to a header (m): 1 um, finer than the published
/// electrode table (0.001 mm) and far finer than the point spacing.
pub const RESOLUTION: f64 = 1e-6;

/// The entries [`GEOMETRY`], [`ELECTRODES`] and [`POINTS`] of a sensor named `name` with these
/// electrode positions and skin points (finger frame, m): every point while there are at most
/// [`MAX_POINTS`], else an even subsample; with [`COORDINATES`] too when `coordinates` gives the
/// skin coordinates of each point (the same length as `points`).
pub fn entries(
    name: &str,
    electrodes: &[[f64; 3]],
    points: &[[f64; 3]],
    coordinates: Option<&[Option<[f64; 2]>]>,
) -> Vec<(String, String)> {
    // Dividing the whole number of steps by an exact 1e6 gives the double nearest the decimal,
    // which JSON then writes in its shortest form (`0.0027`, not `0.0026999999999999997`);
    // `+ 0.0` turns `-0.0` into `0.0`.
    const STEPS_PER_METRE: f64 = 1.0 / RESOLUTION;
    let round = |v: &[f64; 3]| v.map(|c| (c * STEPS_PER_METRE).round() / STEPS_PER_METRE + 0.0);
    let sites: Vec<[f64; 3]> = electrodes.iter().map(round).collect();
    let stride = points.len().div_ceil(MAX_POINTS).max(1);
    let surface: Vec<[f64; 3]> = points.iter().step_by(stride).map(round).collect();
    // Serialising plain finite numbers cannot fail; were it to, an empty array makes a reader
    // refuse the recording (wrong electrode count, no points) instead of the writer panicking.
    let json = |v: &[[f64; 3]]| serde_json::to_string(v).unwrap_or_else(|_| "[]".to_owned());
    let mut out = vec![
        (GEOMETRY.to_owned(), name.to_owned()),
        (ELECTRODES.to_owned(), json(&sites)),
        (POINTS.to_owned(), json(&surface)),
    ];
    if let Some(c) = coordinates.filter(|c| c.len() == points.len()) {
        let uv: Vec<Option<[f64; 2]>> = c
            .iter()
            .step_by(stride)
            .map(|c| {
                c.filter(|uv| uv.iter().all(|x| x.is_finite()))
                    .map(|uv| uv.map(|x| (x * STEPS_PER_METRE).round() / STEPS_PER_METRE + 0.0))
            })
            .collect();
        // A reader refuses a table that does not parse; `null` for all is no worse.
        let text = serde_json::to_string(&uv).unwrap_or_else(|_| "[]".to_owned());
        out.push((COORDINATES.to_owned(), text));
    }
    out
}
