//! The simulator's three built-in skins written as sensor description files (`sensors/`, format
//! of `sensors/README.md`): `tactile-sim sensor-files --out DIR`. The files in `sensors/` are
//! this module's output (a test regenerates and compares them), so the shapes the simulator
//! touches and the files a trainer or a user reads are one definition.
//!
//! Each outer surface is tessellated as a surface of revolution (the BioTac's capsule about `x`,
//! the dome's cap about `z`) or a box (the pad), with edges of about [`EDGE`], closed by a flat
//! back (not skin), wound outward.

use std::f64::consts::{FRAC_PI_2, PI};
use std::fmt::Write as _;

use nalgebra::Vector3;
use tactile_config::SkinGeometry;
use tactile_sensor::Mesh;

use crate::skin::{
    BIOTAC_BACK, BIOTAC_RADIUS, DOME_MAX_POLAR, DOME_RADIUS, PAD_DEPTH, PAD_HALF, SKIN_THICKNESS,
    Skin,
};

/// Target edge length of the tessellation (m): the chord error on the BioTac's 7.08 mm radius
/// is then about 15 um, far below the 0.5 mm point spacing.
pub const EDGE: f64 = 0.001;

/// The description file (TOML) and mesh (binary STL, mm) of built-in skin `g`.
///
/// # Errors
///
/// None in practice: the tessellations are closed by construction; a defect there is reported
/// as the mesh check's message.
pub fn files(g: SkinGeometry) -> Result<(String, Vec<u8>), String> {
    let skin = Skin::new(g);
    let mesh = match g {
        SkinGeometry::Biotac => biotac_mesh(),
        SkinGeometry::Dome => dome_mesh(),
        SkinGeometry::Pad => pad_mesh(),
    }
    .map_err(|e| format!("{}: {e}", skin.name()))?;
    Ok((
        description(g, &skin),
        mesh.to_stl(tactile_sensor::METRES_PER_UNIT),
    ))
}

/// The `[coordinates]` and `[demonstrations]` sections of built-in skin `g`.
fn places(g: SkinGeometry, skin: &Skin) -> String {
    let ([u_lo, u_hi], [v_lo, v_hi]) = skin.location_range();
    let chart = if g == SkinGeometry::Pad {
        "# Skin coordinates: u is the position along x (mm) of the skin point at y = 0, v the \
         finger's\n# yaw about the skin's normal (degrees).\n[coordinates]\nkind = \"planar\"\n"
    } else {
        "# Skin coordinates: v is the roll angle about +x (degrees, 0 on the -z side, + toward \
         +y), u the\n# arc length along the skin in that roll's half-plane from where it crosses \
         x = 0 (mm, + toward the tip).\n[coordinates]\nkind = \"meridian\"\n"
    };
    let coordinates = format!(
        "{chart}u = [{:.3}, {:.3}]\nv = [{:.3}, {:.3}]\n",
        u_lo * 1e3,
        u_hi * 1e3,
        v_lo.to_degrees(),
        v_hi.to_degrees()
    );
    let r = crate::demo::ranges(g);
    let mm2 = |x: [f64; 2]| format!("[{:.3}, {:.3}]", x[0] * 1e3, x[1] * 1e3);
    let deg2 = |x: [f64; 2]| format!("[{:.3}, {:.3}]", x[0].to_degrees(), x[1].to_degrees());
    let demonstrations = format!(
        "# What the simulator's demonstrator sweeps (skin coordinates): rotations stand at \
         stations along u\n# and sweep v, translations stand across v and sweep u.\n\
         [demonstrations]\nrotation_u = {}        # mm\nrotation_v = {}      # degrees\n\
         translation_v = {}   # degrees\ntranslation_u = {}     # mm\nrotation_speed = {:.3}       \
         # degrees/s\ntranslation_speed = {:.3}     # mm/s\n",
        mm2(r.rotation_u),
        deg2(r.rotation_v),
        deg2(r.translation_v),
        mm2(r.translation_u),
        r.rotation_speed.to_degrees(),
        r.translation_speed * 1e3
    );
    format!("{coordinates}\n{demonstrations}")
}

fn description(g: SkinGeometry, skin: &Skin) -> String {
    let name = skin.name();
    let places = places(g, skin);
    let (about, source, skin_region, nail) = match g {
        SkinGeometry::Biotac => (
            "SynTouch BioTac: 19 impedance electrodes on a rigid core of radius 5.08 mm under a \
             2 mm fluid-filled skin (a capsule of radius 7.08 mm, 21 mm of cylinder behind a \
             hemispherical tip); the nail covers the +z half",
            "electrodes: the published BioTac electrode table (shared/data/biotac_electrodes.txt, \
             sources in its header); outer surface: the simulator's capsule (tactile-sim \
             sensor-files)",
            "# Skin: every face but the flat back (its normal is -x).\n[skin]\naxis = [1.0, 0.0, \
             0.0]\nwithin_deg = 135.0\nthickness = 2.0\n",
            "\n# The nail: the skin's +z half is rigid and presses on no electrode.\n[nail]\naxis \
             = [0.0, 0.0, 1.0]\nwithin_deg = 90.0\n",
        ),
        SkinGeometry::Dome => (
            "A TacTip-like dome: a hemispherical skin of outer radius 12 mm (up to 85 degrees \
             from its apex at -z) over 19 electrodes on a Fibonacci spiral of the core cap",
            "the simulator's dome (tactile-sim sensor-files); not a commercial sensor",
            "# Skin: the cap (its faces look within 90 degrees of -z); the flat back is the \
             mount.\n[skin]\naxis = [0.0, 0.0, -1.0]\nwithin_deg = 90.0\nthickness = 2.0\n",
            "",
        ),
        SkinGeometry::Pad => (
            "A flat 24 x 18 mm sensing pad facing -z, 4 mm below the finger origin, over 19 \
             electrodes on a hexagon of two rings 4.5 mm apart",
            "the simulator's pad (tactile-sim sensor-files); not a commercial sensor",
            "# Skin: the face looking along -z; the sides and the back are rigid.\n[skin]\naxis \
             = [0.0, 0.0, -1.0]\nwithin_deg = 10.0\nthickness = 2.0\n",
            "",
        ),
    };
    let mm = |v: f64| format!("{:.3}", v * 1e3 + 0.0);
    let unit = |v: f64| format!("{:.6}", v + 0.0);
    let mut out = String::new();
    let _ = write!(
        out,
        "# Sensor description (format of sensors/README.md). Lengths in mm, finger frame: +x \
         toward\n# the fingertip, the sensing side toward -z. Written by `tactile-sim \
         sensor-files`.\nformat = 1\nname = \"{name}\"\ndescription = \"{about}\"\nsource = \
         \"{source}\"\n# The outer surface: a closed, outward-wound triangle mesh (STL, mm), \
         relative to this file.\nmesh = \"{name}.stl\"\n\n# Raw electrode counts (12-bit \
         ADC).\n[counts]\nmin = 0\nmax = 4095\n\n{skin_region}{nail}\n{places}\n# The electrodes in wire \
         order: position (mm) and outward normal.\n[electrodes]\n"
    );
    for (i, s) in skin.sites().iter().enumerate() {
        let p = s.position;
        let n = s.normal;
        let _ = writeln!(
            out,
            "{} = {{ position = [{}, {}, {}], normal = [{}, {}, {}] }}",
            i + 1,
            mm(p.x),
            mm(p.y),
            mm(p.z),
            unit(n.x),
            unit(n.y),
            unit(n.z)
        );
    }
    out
}

/// A closed surface of revolution about the unit `axis` of the profile `(along, radius)`, which
/// starts and ends on the axis (`radius` 0); `around` is a unit vector normal to `axis` (the
/// direction of angle 0), `m` the vertices of each ring.
fn revolve(
    profile: &[(f64, f64)],
    axis: Vector3<f64>,
    around: Vector3<f64>,
    m: usize,
) -> Result<Mesh, tactile_sensor::MeshError> {
    let side = axis.cross(&around);
    let mut vertices = Vec::new();
    let mut rings: Vec<Vec<u32>> = Vec::new();
    for &(a, r) in profile {
        let centre = axis * a;
        if r == 0.0 {
            rings.push(vec![vertices.len() as u32]);
            vertices.push(centre);
            continue;
        }
        let ring = (0..m)
            .map(|k| {
                let phi = 2.0 * PI * k as f64 / m as f64;
                vertices.push(centre + (around * phi.cos() + side * phi.sin()) * r);
                (vertices.len() - 1) as u32
            })
            .collect();
        rings.push(ring);
    }
    let mut faces = Vec::new();
    for w in rings.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        for k in 0..m {
            let k1 = (k + 1) % m;
            match (a.len(), b.len()) {
                (1, _) => faces.push([a[0], b[k1], b[k]]),
                (_, 1) => faces.push([a[k], a[k1], b[0]]),
                _ => {
                    faces.push([a[k], a[k1], b[k1]]);
                    faces.push([a[k], b[k1], b[k]]);
                }
            }
        }
    }
    // Wound one way or the other depending on the profile's direction: make it outward.
    let volume: f64 = faces
        .iter()
        .map(|f| {
            let [p, q, r] = f.map(|i| vertices[i as usize]);
            p.dot(&q.cross(&r))
        })
        .sum();
    if volume < 0.0 {
        for f in &mut faces {
            f.swap(1, 2);
        }
    }
    Mesh::new(vertices, faces)
}

fn steps(length: f64) -> usize {
    (length / EDGE).round().max(1.0) as usize
}

fn biotac_mesh() -> Result<Mesh, tactile_sensor::MeshError> {
    let r = BIOTAC_RADIUS;
    let mut profile = vec![(BIOTAC_BACK, 0.0)];
    let n_disc = steps(r);
    for i in 1..n_disc {
        profile.push((BIOTAC_BACK, r * i as f64 / n_disc as f64));
    }
    let n_cyl = steps(-BIOTAC_BACK);
    for i in 0..=n_cyl {
        profile.push((BIOTAC_BACK * (1.0 - i as f64 / n_cyl as f64), r));
    }
    let n_tip = steps(FRAC_PI_2 * r);
    for i in 1..n_tip {
        let t = FRAC_PI_2 * i as f64 / n_tip as f64;
        profile.push((r * t.sin(), r * t.cos()));
    }
    profile.push((r, 0.0));
    // Angle 0 at -z (the pad's centre line), as the skin coordinates' roll angle.
    let m = 4 * steps(FRAC_PI_2 * r);
    revolve(&profile, Vector3::x(), -Vector3::z(), m)
}

fn dome_mesh() -> Result<Mesh, tactile_sensor::MeshError> {
    let r = DOME_RADIUS;
    // Along the axis -z: the apex at +r, the rim at r cos(max polar).
    let mut profile = vec![(r, 0.0)];
    let n_cap = steps(DOME_MAX_POLAR * r);
    for i in 1..=n_cap {
        let t = DOME_MAX_POLAR * i as f64 / n_cap as f64;
        profile.push((r * t.cos(), r * t.sin()));
    }
    let rim = r * DOME_MAX_POLAR.sin();
    let back = r * DOME_MAX_POLAR.cos();
    let n_disc = steps(rim);
    for i in (1..n_disc).rev() {
        profile.push((back, rim * i as f64 / n_disc as f64));
    }
    profile.push((back, 0.0));
    let m = 4 * steps(FRAC_PI_2 * r);
    revolve(&profile, -Vector3::z(), Vector3::x(), m)
}

fn pad_mesh() -> Result<Mesh, tactile_sensor::MeshError> {
    // A box: the sensing face at z = -PAD_DEPTH on a grid of about EDGE, and the back at the
    // thickness of the skin above it; the sides one cell high.
    let [hx, hy] = PAD_HALF;
    let (z0, z1) = (-PAD_DEPTH, -PAD_DEPTH + SKIN_THICKNESS);
    let (nx, ny) = (steps(2.0 * hx), steps(2.0 * hy));
    let mut vertices = Vec::new();
    let mut index = std::collections::HashMap::new();
    let mut vertex = |i: usize, j: usize, top: bool| -> u32 {
        *index.entry((i, j, top)).or_insert_with(|| {
            let x = -hx + 2.0 * hx * i as f64 / nx as f64;
            let y = -hy + 2.0 * hy * j as f64 / ny as f64;
            vertices.push(Vector3::new(x, y, if top { z1 } else { z0 }));
            (vertices.len() - 1) as u32
        })
    };
    let mut faces = Vec::new();
    for top in [false, true] {
        for i in 0..nx {
            for j in 0..ny {
                let (a, b, c, d) = (
                    vertex(i, j, top),
                    vertex(i + 1, j, top),
                    vertex(i + 1, j + 1, top),
                    vertex(i, j + 1, top),
                );
                // Seen from -z (below) the bottom's a b c d run counter-clockwise one way: the
                // bottom is wound a d c, the top a b c.
                if top {
                    faces.push([a, b, c]);
                    faces.push([a, c, d]);
                } else {
                    faces.push([a, c, b]);
                    faces.push([a, d, c]);
                }
            }
        }
    }
    // The rim: walk the boundary of the grid counter-clockwise seen from +z.
    let mut boundary = Vec::new();
    boundary.extend((0..nx).map(|i| (i, 0)));
    boundary.extend((0..ny).map(|j| (nx, j)));
    boundary.extend((1..=nx).rev().map(|i| (i, ny)));
    boundary.extend((1..=ny).rev().map(|j| (0, j)));
    for k in 0..boundary.len() {
        let (p, q) = (boundary[k], boundary[(k + 1) % boundary.len()]);
        let (a, b) = (vertex(p.0, p.1, false), vertex(q.0, q.1, false));
        let (c, d) = (vertex(q.0, q.1, true), vertex(p.0, p.1, true));
        faces.push([a, b, c]);
        faces.push([a, c, d]);
    }
    Mesh::new(vertices, faces)
}
