#!/usr/bin/env python3
"""Write sensors/ellipsoid.toml and sensors/ellipsoid.stl: a fourth fingertip shape that exists
only as files (no code of the project knows it), to show that a sensor is described, not
programmed.

The shape: an elliptic cylinder 16 mm long (semi-axes 8 mm along y, 6.5 mm along z) behind a
half-ellipsoid tip 10 mm long, closed by a flat back; 19 electrodes 2 mm under the skin on the
sensing (-z) side, 12 on the cylinder and 7 on the tip. Standard library only:

    python3 sensors/make_ellipsoid.py            # rewrites the two files next to this script
"""

import math
import os
import struct

BACK, TIP, B, C = -16.0, 10.0, 8.0, 6.5  # mm
AROUND, THICKNESS = 48, 2.0
HERE = os.path.dirname(os.path.abspath(__file__))


def surface(x_s, phi):
    """The point at ring (x, s) and angle phi (0 at -z, + toward +y)."""
    x, s = x_s
    return (x, B * s * math.sin(phi), -C * s * math.cos(phi))


def profile():
    """(x, s) from the back's centre over the cylinder and the tip to the apex."""
    out = [(BACK, 0.0)]
    out += [(BACK, i / 7) for i in range(1, 7)]
    out += [(BACK + (0 - BACK) * i / 16, 1.0) for i in range(17)]
    out += [(TIP * math.sin(t), math.cos(t))
            for t in (math.pi / 2 * i / 12 for i in range(1, 12))]
    out.append((TIP, 0.0))
    return out


def mesh():
    vertices, rings = [], []
    for x_s in profile():
        if x_s[1] == 0.0:
            rings.append([len(vertices)])
            vertices.append(surface(x_s, 0.0))
            continue
        ring = []
        for k in range(AROUND):
            ring.append(len(vertices))
            vertices.append(surface(x_s, 2 * math.pi * k / AROUND))
        rings.append(ring)
    faces = []
    for a, b in zip(rings, rings[1:]):
        for k in range(AROUND):
            k1 = (k + 1) % AROUND
            if len(a) == 1:
                faces.append((a[0], b[k1], b[k]))
            elif len(b) == 1:
                faces.append((a[k], a[k1], b[0]))
            else:
                faces += [(a[k], a[k1], b[k1]), (a[k], b[k1], b[k])]
    volume = sum(dot(vertices[i], cross(vertices[j], vertices[k])) for i, j, k in faces)
    if volume < 0:
        faces = [(i, k, j) for i, j, k in faces]
    return vertices, faces


def sub(a, b):
    return tuple(x - y for x, y in zip(a, b))


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def dot(a, b):
    return sum(x * y for x, y in zip(a, b))


def unit(a):
    n = math.sqrt(dot(a, a))
    return tuple(x / n for x in a)


def electrode(x_s, phi):
    """2 mm under the surface point at (x, s), phi, along its outward normal."""
    x, s = x_s
    p = surface(x_s, phi)
    if x <= 0:  # the elliptic cylinder: the gradient of (y/B)^2 + (z/C)^2
        n = unit((0.0, p[1] / B ** 2, p[2] / C ** 2))
    else:  # the ellipsoid (x/TIP)^2 + (y/B)^2 + (z/C)^2 = 1
        n = unit((p[0] / TIP ** 2, p[1] / B ** 2, p[2] / C ** 2))
    return tuple(q - THICKNESS * m for q, m in zip(p, n)), n


def electrodes():
    out = []
    rolls = [math.radians(d) for d in (-45, 0, 45)]
    for x in (-13.0, -9.0, -5.0, -1.0):
        out += [electrode((x, 1.0), v) for v in rolls]
    for t in (math.radians(30), math.radians(55)):
        out += [electrode((TIP * math.sin(t), math.cos(t)), v) for v in rolls]
    t = math.radians(75)
    out.append(electrode((TIP * math.sin(t), math.cos(t)), 0.0))
    return out


def write_stl(path, vertices, faces):
    with open(path, "wb") as f:
        f.write(b"ellipsoidal fingertip, mm (sensors/make_ellipsoid.py)".ljust(80, b" "))
        f.write(struct.pack("<I", len(faces)))
        for i, j, k in faces:
            a, b, c = vertices[i], vertices[j], vertices[k]
            n = cross(sub(b, a), sub(c, a))
            norm = math.sqrt(dot(n, n)) or 1.0
            f.write(struct.pack("<12fH", *(x / norm for x in n), *a, *b, *c, 0))


def write_toml(path):
    rows = []
    for i, (p, n) in enumerate(electrodes(), start=1):
        pos = ", ".join(f"{x:.3f}" for x in p)
        nor = ", ".join(f"{x:.6f}" for x in n)
        rows.append(f"{i} = {{ position = [{pos}], normal = [{nor}] }}")
    text = f"""# Sensor description (format of sensors/README.md). Lengths in mm, finger frame: +x toward
# the fingertip, the sensing side toward -z. Written by sensors/make_ellipsoid.py.
format = 1
name = "ellipsoid"
description = "An ellipsoidal fingertip: an elliptic cylinder 16 mm long (semi-axes 8 mm along y, 6.5 mm along z) behind a half-ellipsoid tip 10 mm long, 19 electrodes 2 mm under the skin on the -z side"
source = "invented to show a fourth shape described only by files (sensors/make_ellipsoid.py); not a commercial sensor"
mesh = "ellipsoid.stl"

[counts]
min = 0
max = 4095

# Skin: every face but the flat back.
[skin]
axis = [1.0, 0.0, 0.0]
within_deg = 135.0
thickness = 2.0

# Skin coordinates: roll v about +x (degrees), arc length u along the skin from x = 0 (mm).
[coordinates]
kind = "meridian"
u = [-14.0, 11.0]
v = [-180.0, 180.0]

# What the simulator's demonstrator sweeps (skin coordinates).
[demonstrations]
rotation_u = [-12.0, 6.0]
rotation_v = [-65.0, 65.0]
translation_v = [-55.0, 55.0]
translation_u = [-13.0, 5.0]
rotation_speed = 51.566
translation_speed = 6.0

# The electrodes in wire order: position (mm) and outward normal.
[electrodes]
""" + "\n".join(rows) + "\n"
    with open(path, "w") as f:
        f.write(text)


def main():
    vertices, faces = mesh()
    write_stl(os.path.join(HERE, "ellipsoid.stl"), vertices, faces)
    write_toml(os.path.join(HERE, "ellipsoid.toml"))
    print(f"ellipsoid.stl: {len(faces)} triangles; ellipsoid.toml: {len(electrodes())} electrodes")


if __name__ == "__main__":
    main()
