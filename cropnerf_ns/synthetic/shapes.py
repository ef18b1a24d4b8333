"""Crop shapes: closed, star-shaped meshes of lumpy spheres, lobed cotton bolls, pears, oblate and elongated fruit.

Every shape is a radial deformation of one UV sphere, so the mesh is closed
and never self-intersects; it is centred at its volume centroid, with z up
(the stalk end of pears and oblate fruit, the open top of a boll) and scaled
to a given equivalent-sphere diameter (the diameter of the sphere of equal volume).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from cropnerf_ns.synthetic.meshes import Mesh, uv_sphere

SHAPES = ("sphere", "lobed", "pear", "oblate", "elongated")
"""The crop shapes; ``auto`` in a scene config picks the crop kind's own from :data:`NATURAL_SHAPE`."""
NATURAL_SHAPE: dict[str, str] = {"cotton": "lobed", "apple": "oblate", "pear": "pear", "generic": "sphere"}
"""The shape ``crop_shape = auto`` gives each crop kind."""

LOCKS = (3, 5)
"""Fewest and most lint locks (lobes) of an open cotton boll."""
PEAR_ASPECT = (1.25, 1.6)
"""Range of a pear's height over its largest width."""
OBLATE_ASPECT = (0.7, 0.92)
"""Range of an oblate fruit's height over its width (apples about 0.85, flat peaches and tomatoes 0.7)."""
ELONGATED_ASPECT = (2.0, 3.5)
"""Range of an elongated fruit's length over its largest width (peppers and aubergines 2, cucumbers 3.5)."""
RINGS, SEGMENTS = 30, 60
"""Resolution of the UV sphere every crop is made from (fine enough for five locks with grooves between them)."""


@lru_cache(maxsize=1)
def _sphere() -> tuple[np.ndarray, np.ndarray]:
    vertices, triangles = uv_sphere(RINGS, SEGMENTS)
    vertices.setflags(write=False)
    triangles.setflags(write=False)
    return vertices, triangles


def crop_mesh(shape: str, diameter: float, rng: np.random.Generator) -> Mesh:
    """A closed crop mesh of ``shape`` (one of :data:`SHAPES`), centred at its volume centroid, z up, metres.

    ``diameter`` is the equivalent-sphere diameter of the result.
    """
    if shape not in SHAPES:
        raise ValueError(f"crop_mesh: unknown shape {shape!r}; use one of {', '.join(SHAPES)}")
    unit, tris = _sphere()
    x, y, z = unit.T
    azimuth = np.arctan2(y, x) + rng.uniform(0.0, 2.0 * np.pi)
    bumps = np.cos(3.0 * azimuth + 5.0 * z + rng.uniform(0, 6.3)) * np.cos(4.0 * z + rng.uniform(0, 6.3))
    if shape == "lobed":
        vertices = unit * _boll_radius(unit, rng)[:, None]
    elif shape == "pear":
        vertices = _pear(unit, rng) * (1.0 + 0.015 * bumps[:, None])
    elif shape == "elongated":
        vertices = _elongated(unit, rng) * (1.0 + 0.015 * bumps[:, None])
    elif shape == "oblate":
        dimple = 0.22 * np.exp(-((1.0 - z) ** 2) / 0.02) + 0.1 * np.exp(-((1.0 + z) ** 2) / 0.03)
        vertices = unit * (1.0 - dimple + 0.015 * bumps)[:, None]
        extent = np.ptp(vertices, axis=0)
        vertices[:, 2] *= rng.uniform(*OBLATE_ASPECT) * max(extent[0], extent[1]) / extent[2]
    else:
        vertices = unit * (1.0 + 0.05 * bumps)[:, None]
    mesh = Mesh.from_triangles(vertices, tris)
    volume, centroid = mesh.volume_and_centroid()
    scale = 0.5 * diameter / (3.0 * volume / (4.0 * np.pi)) ** (1.0 / 3.0)
    return Mesh.from_triangles((vertices - centroid) * scale, tris)


def _boll_radius(unit: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Radius along each unit direction of an open boll: the union of 3-5 lint locks and a small bur.

    Each lock is an ellipsoid around the boll's axis, tilted outwards and up, that
    contains the centre; so the union is star-shaped and its radius along a
    direction is the largest of the ellipsoids' (deep grooves between locks, a
    hollow at the top where they part). A fine fluff wrinkles the surface.
    """
    count = int(rng.integers(LOCKS[0], LOCKS[1] + 1))
    start = rng.uniform(0.0, 2.0 * np.pi)
    ellipsoids = [(np.array([0.0, 0.0, -0.12]), np.eye(3), np.array([0.42, 0.42, 0.34]))]  # the bur
    for k in range(count):
        a = start + 2.0 * np.pi * k / count + rng.normal(0.0, 0.12)
        tilt = rng.uniform(0.25, 0.55)  # radians above horizontal
        radial = np.array([np.cos(a), np.sin(a), 0.0])
        tangent = np.array([-np.sin(a), np.cos(a), 0.0])
        out = np.cos(tilt) * radial + np.array([0.0, 0.0, np.sin(tilt)])
        axes = np.stack([out, tangent, np.cross(out, tangent)], axis=1)
        distance = rng.uniform(0.38, 0.46)
        center = distance * out + np.array([0.0, 0.0, 0.05])
        semi = np.array([rng.uniform(0.55, 0.65), 1.1 * distance * np.sin(np.pi / count) + 0.04, rng.uniform(0.5, 0.6)])
        ellipsoids.append((center, axes, semi))
    radius = np.zeros(len(unit))
    for center, axes, semi in ellipsoids:
        u = (unit @ axes) / semi  # directions in the ellipsoid's unit-sphere frame
        c = (center @ axes) / semi
        a, b, cc = np.einsum("ij,ij->i", u, u), u @ c, c @ c  # |t u - c|^2 = 1, with cc < 1
        radius = np.maximum(radius, (b + np.sqrt(b * b - a * (cc - 1.0))) / a)
    az = np.arctan2(unit[:, 1], unit[:, 0])
    fluff = np.cos(9.0 * az + 7.0 * unit[:, 2] + rng.uniform(0, 6.3)) * np.cos(11.0 * unit[:, 2] + rng.uniform(0, 6.3))
    return radius * (1.0 + 0.03 * fluff)


def _pear(unit: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A pyriform body: the lower half of a ball below a narrowing, stretched, slightly bent neck."""
    x, y, z = unit.T
    aspect = rng.uniform(*PEAR_ASPECT)
    up = np.clip(z, 0.0, 1.0)
    waist = 1.0 - 0.55 * up**1.4
    bend = rng.uniform(-0.15, 0.15) * up**2
    return np.stack([x * waist + bend, y * waist, z * (1.0 + (2.0 * aspect - 2.0) * up)], axis=1)


def _elongated(unit: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A long fruit along z: a stretched ball, tapering towards the stalk end (z > 0) and gently bent."""
    x, y, z = unit.T
    aspect = rng.uniform(*ELONGATED_ASPECT)
    taper = 1.0 - rng.uniform(0.1, 0.3) * (z + 1.0) / 2.0
    bend = rng.uniform(-0.25, 0.25) * aspect * z**2
    vertices = np.stack([x * taper + bend, y * taper, z], axis=1)
    extent = np.ptp(vertices, axis=0)
    vertices[:, 2] *= aspect * max(extent[0], extent[1]) / extent[2]
    return vertices
