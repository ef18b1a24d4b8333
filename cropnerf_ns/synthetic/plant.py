"""Procedural plant or tree: stem, branches, leaves and crop instances (some in touching clusters).

Scene frame: metres, z up, ground plane z = 0, the stem rises from the origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cropnerf_ns.synthetic.config import SceneConfig
from cropnerf_ns.synthetic.meshes import CROP_DIAMETERS, Mesh, leaf_mesh, random_rotation, rotation_to, tube
from cropnerf_ns.synthetic.shapes import crop_mesh

MATERIALS = ("soil", "bark", "leaf", "crop")
"""Surface materials; a part's ``material`` indexes this tuple."""
SOIL, BARK, LEAF, CROP = range(len(MATERIALS))


@dataclass
class Part:
    """A non-crop surface: its mesh and material index into :data:`MATERIALS`."""

    mesh: Mesh
    material: int


@dataclass
class Crop:
    """One crop instance: mesh, volume centroid (3,), equivalent-sphere diameter (m), cluster index."""

    mesh: Mesh
    center: np.ndarray
    diameter: float
    cluster: int


@dataclass
class Branch:
    """A branch (or stem) axis: polyline (K, 3) and radius at each point (K,)."""

    points: np.ndarray
    radii: np.ndarray

    @property
    def length(self) -> float:
        """Arc length of the axis, metres."""
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, float]:
        """Point, unit tangent and radius at arc fraction ``t`` in [0, 1]."""
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()
        i = int(np.clip(np.searchsorted(s, t) - 1, 0, len(seg) - 1))
        f = (t - s[i]) / max(s[i + 1] - s[i], 1e-12)
        tangent = (self.points[i + 1] - self.points[i]) / max(seg[i], 1e-12)
        point = self.points[i] + f * (self.points[i + 1] - self.points[i])
        return point, tangent, float(self.radii[i] + f * (self.radii[i + 1] - self.radii[i]))


@dataclass
class Plant:
    """Everything that is rendered, plus the sizes the camera paths are fitted to.

    ``height`` is the top of the highest surface and ``canopy_radius`` the
    largest horizontal distance of any plant or crop surface from the stem, metres.
    """

    parts: list[Part]
    crops: list[Crop]
    height: float
    canopy_radius: float


def build_plant(config: SceneConfig, rng: np.random.Generator) -> Plant:
    """Grow the plant of ``config``: axes first, then crops (away from axes and each other), then leaves."""
    tree = config.plant == "tree"
    height = rng.uniform(2.2, 2.8) if tree else rng.uniform(0.7, 0.9)
    axes, fruiting = _grow_tree(height, rng) if tree else _grow_bush(height, rng)
    crops = _place_crops(config, axes, fruiting, rng)
    leaves = _place_leaves(config, axes, crops, tree, rng)
    ground_half = 12.0 if tree else 5.0
    ground = Mesh.from_triangles(
        np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=np.float64) * ground_half,
        np.array([[0, 1, 2], [0, 2, 3]]),
    )
    parts = [Part(ground, SOIL)] + [Part(tube(a.points, a.radii), BARK) for a in axes] + leaves
    vertices = np.vstack([p.mesh.vertices for p in parts[1:]] + [c.mesh.vertices for c in crops])
    canopy = float(np.linalg.norm(vertices[:, :2], axis=1).max())
    return Plant(parts=parts, crops=crops, height=float(vertices[:, 2].max()), canopy_radius=canopy)


def _polyline(start: np.ndarray, direction: np.ndarray, length: float, droop: float, rng, n: int = 8) -> np.ndarray:
    """A gently curving axis from ``start``: the direction bends down by ``droop`` radians over its length."""
    d = direction / np.linalg.norm(direction)
    points = [start]
    step = length / (n - 1)
    for _ in range(n - 1):
        d = d + np.array([0.0, 0.0, -droop / (n - 1)]) + rng.normal(0.0, 0.04, 3)
        d /= np.linalg.norm(d)
        points.append(points[-1] + step * d)
    return np.array(points)


def _grow_bush(height: float, rng) -> tuple[list[Branch], list[Branch]]:
    """A cotton-like bush: a stem, 8-11 branches (longer low down) with 1-3 side shoots each.

    Returns (all axes, fruiting axes).
    """
    stem_pts = np.stack(
        [np.cumsum(rng.normal(0, 0.004, 12)), np.cumsum(rng.normal(0, 0.004, 12)), np.linspace(-0.02, height, 12)],
        axis=1,
    )
    stem = Branch(stem_pts, np.linspace(0.012, 0.004, 12))
    branches = []
    count = int(rng.integers(8, 12))
    heights = np.sort(rng.uniform(0.15, 0.85, count)) * height
    azimuth0 = rng.uniform(0, 2 * np.pi)
    for k, h in enumerate(heights):
        a = azimuth0 + k * 2.39996 + rng.normal(0, 0.2)
        elev = rng.uniform(0.35, 0.9)
        d = np.array([np.cos(a) * np.cos(elev), np.sin(a) * np.cos(elev), np.sin(elev)])
        length = (0.5 - 0.3 * h / height) * height * rng.uniform(0.8, 1.15)
        start, _, _ = stem.at(h / height)
        pts = _polyline(start, d, length, droop=rng.uniform(0.3, 0.8), rng=rng)
        branch = Branch(pts, np.linspace(0.006, 0.002, len(pts)))
        branches.append(branch)
        for t in rng.uniform(0.3, 0.8, int(rng.integers(1, 4))):
            p, tangent, _ = branch.at(t)
            side = np.cross(tangent, rng.normal(size=3))
            side = side / np.linalg.norm(side) + tangent + np.array([0.0, 0.0, 0.3])
            shoot = _polyline(p, side, length * rng.uniform(0.3, 0.5), droop=rng.uniform(0.2, 0.6), rng=rng, n=5)
            branches.append(Branch(shoot, np.linspace(0.003, 0.0015, len(shoot))))
    return [stem] + branches, branches


def _grow_tree(height: float, rng) -> tuple[list[Branch], list[Branch]]:
    """A fruit tree: trunk and leader, 12-16 scaffold branches, 4-7 side shoots each."""
    n = 16
    leader_pts = np.stack(
        [np.cumsum(rng.normal(0, 0.01, n)), np.cumsum(rng.normal(0, 0.01, n)), np.linspace(0, height * 0.95, n)],
        axis=1,
    )
    leader = Branch(leader_pts, np.linspace(0.07, 0.012, n))
    trunk_top = rng.uniform(0.7, 0.9)
    axes, fruiting = [leader], []
    count = int(rng.integers(12, 17))
    heights = np.sort(rng.uniform(trunk_top, 0.9 * height, count))
    azimuth0 = rng.uniform(0, 2 * np.pi)
    for k, h in enumerate(heights):
        a = azimuth0 + k * 2.39996 + rng.normal(0, 0.2)
        elev = rng.uniform(0.25, 0.7)
        d = np.array([np.cos(a) * np.cos(elev), np.sin(a) * np.cos(elev), np.sin(elev)])
        rel = (h - trunk_top) / (0.9 * height - trunk_top)
        length = (1.0 - 0.6 * rel) * rng.uniform(0.75, 1.05)
        start, _, _ = leader.at(h / (0.95 * height))
        pts = _polyline(start, d, length, droop=rng.uniform(0.4, 1.0), rng=rng, n=10)
        scaffold = Branch(pts, np.linspace(0.03, 0.006, len(pts)))
        axes.append(scaffold)
        fruiting.append(scaffold)
        for t in np.sort(rng.uniform(0.2, 0.95, int(rng.integers(4, 8)))):
            p, tangent, _ = scaffold.at(t)
            side = np.cross(tangent, rng.normal(size=3))
            side = side / np.linalg.norm(side) + 0.6 * tangent + np.array([0, 0, rng.uniform(-0.2, 0.5)])
            shoot = _polyline(p, side, length * rng.uniform(0.25, 0.4), droop=rng.uniform(0.3, 0.8), rng=rng, n=6)
            branch = Branch(shoot, np.linspace(0.008, 0.003, len(shoot)))
            axes.append(branch)
            fruiting.append(branch)
    return axes, fruiting


def _segment_distance(points: np.ndarray, axes: list[Branch]) -> np.ndarray:
    """For each point (N, 3), the smallest (distance to an axis - the axis radius there), metres."""
    a = np.vstack([ax.points[:-1] for ax in axes])
    b = np.vstack([ax.points[1:] for ax in axes])
    r = np.concatenate([0.5 * (ax.radii[:-1] + ax.radii[1:]) for ax in axes])
    ab = b - a
    t = np.clip(np.einsum("nsk,sk->ns", points[:, None, :] - a[None], ab) / np.einsum("sk,sk->s", ab, ab), 0, 1)
    closest = a[None] + t[..., None] * ab[None]
    return (np.linalg.norm(points[:, None, :] - closest, axis=2) - r[None]).min(axis=1)


def _cluster_sizes(total: int, config: SceneConfig, rng) -> list[int]:
    """Split ``total`` crops into clusters: about ``clustered_fraction`` in clusters of 2..max, the rest single."""
    sizes: list[int] = []
    clustered = int(round(config.clustered_fraction * total)) if config.max_cluster_size > 1 else 0
    while clustered >= 2:
        size = int(rng.integers(2, min(config.max_cluster_size, clustered) + 1))
        sizes.append(size)
        clustered -= size
    sizes += [1] * (total - sum(sizes))
    rng.shuffle(sizes)
    return sizes


def _place_crops(config: SceneConfig, axes: list[Branch], fruiting: list[Branch], rng) -> list[Crop]:
    """Place the crops cluster by cluster: a first crop beside a fruiting branch, the others touching it.

    Crops of any shape are kept apart by their extents along the line between
    centres (the support function of each oriented mesh), which leaves a plane
    between two crops whenever that separation is positive: crops of one
    cluster touch (within -4% to +3% of their summed equivalent radii), crops of
    different clusters keep 30% of their summed equivalent radii between them.
    """
    low, high = CROP_DIAMETERS[config.crop]
    mean = config.crop_diameter if config.crop_diameter is not None else 0.5 * (low + high)
    hanging = config.crop in ("apple", "pear")
    lengths = np.array([b.length for b in fruiting])
    # centre, vertices about it, bounding-sphere radius about the centre (metres), radius, cluster
    placed: list[tuple[np.ndarray, np.ndarray, float, float, int]] = []
    crops: list[Crop] = []

    def separation(i: int, center: np.ndarray, vertices: np.ndarray) -> float:
        """Gap between placed crop ``i`` and the candidate along the line between their centres, metres."""
        other, other_vertices, _, _, _ = placed[i]
        d = center - other
        distance = float(np.linalg.norm(d))
        u = d / max(distance, 1e-12)
        return distance - float((other_vertices @ u).max()) - float((-vertices @ u).max())

    def fits(center: np.ndarray, vertices: np.ndarray, bound: float, radius: float, cluster: int) -> bool:
        if center[2] + vertices[:, 2].min() < 0.02:
            return False
        if _segment_distance(center[None], axes)[0] < 0.8 * radius:
            return False
        if _segment_distance(center + vertices[::29], axes).min() < -0.2 * radius:  # a branch through the crop
            return False
        for i, (other, _, other_bound, other_radius, other_cluster) in enumerate(placed):
            allowed = (-0.04 if other_cluster == cluster else 0.3) * (other_radius + radius)
            if np.linalg.norm(other - center) - bound - other_bound >= allowed:
                continue  # bounding spheres already far enough apart
            if separation(i, center, vertices) < allowed:
                return False
        return True

    for cluster, size in enumerate(_cluster_sizes(config.instances_to_place, config, rng)):
        members: list[int] = []
        for attempt in range(400):
            if attempt % 20 == 0:  # a new crop every 20 tries, a new pose and place at every try
                diameter = mean * rng.uniform(0.8, 1.2)
                radius = 0.5 * diameter
                template = crop_mesh(config.shape, diameter, rng)
            rotation = random_rotation(rng, 0.5)
            vertices = template.vertices @ rotation.T
            bound = float(np.linalg.norm(vertices, axis=1).max())
            if not members:
                branch = fruiting[rng.choice(len(fruiting), p=lengths / lengths.sum())]
                p, tangent, rb = branch.at(rng.uniform(0.25, 1.0))
                out = np.cross(tangent, rng.normal(size=3))
                out = out / np.linalg.norm(out) + np.array([0.0, 0.0, -0.6 if hanging else 0.3])
                out /= np.linalg.norm(out)
                center = p + out * (float((-vertices @ out).max()) + rb + 0.002)
            else:
                anchor = members[int(rng.integers(len(members)))]
                u = rng.normal(size=3) + np.array([0.0, 0.0, -0.3 if hanging else 0.0])
                u /= np.linalg.norm(u)
                gap = rng.uniform(-0.03, 0.03) * (placed[anchor][3] + radius)
                reach = float((placed[anchor][1] @ u).max()) + float((-vertices @ u).max())
                center = placed[anchor][0] + u * (reach + gap)
            if not fits(center, vertices, bound, radius, cluster):
                continue
            mesh = template.transformed(rotation, center)
            placed.append((center, vertices, bound, radius, cluster))
            members.append(len(placed) - 1)
            crops.append(Crop(mesh=mesh, center=center, diameter=diameter, cluster=cluster))
            if len(members) == size:
                break
    return crops


def _place_leaves(config: SceneConfig, axes: list[Branch], crops: list[Crop], tree: bool, rng) -> list[Part]:
    """Leaves along every axis (density per metre of axis), none cutting into a crop.

    Each leaf is one of 16 seeded blade shapes, scaled to its length.
    """
    spacing = 0.012 if tree else 0.05
    centers = np.array([c.center for c in crops]).reshape(-1, 3)
    radii = np.array([np.linalg.norm(c.mesh.vertices - c.center, axis=1).max() for c in crops])
    templates = [leaf_mesh(1.0, 0.45 if tree else 0.85, rng) for _ in range(16)]
    leaves = []
    for axis in axes:
        count = rng.poisson(config.leaf_density * axis.length / spacing)
        for t in rng.uniform(0.15, 1.0, count):
            p, tangent, rb = axis.at(t)
            if p[2] < 0.1 * (3.0 if tree else 1.0):
                continue
            length = rng.uniform(0.07, 0.11) if tree else rng.uniform(0.08, 0.14)
            near = np.linalg.norm(centers - p, axis=1) < radii + length + 0.06
            for _ in range(3):
                out = np.cross(tangent, rng.normal(size=3))
                out = out / np.linalg.norm(out) + np.array([0.0, 0.0, rng.uniform(-0.4, 0.5)])
                template = templates[int(rng.integers(len(templates)))]
                mesh = Mesh(template.vertices * length, template.triangles, template.normals)
                stalk = rb + rng.uniform(0.0, 0.05 if tree else 0.015)  # petiole and twig: leaves stand off the axis
                mesh = mesh.transformed(rotation_to(out, roll=rng.normal(0.0, 0.5)), p + stalk * out)
                if near.any():
                    d = np.linalg.norm(mesh.vertices[:, None, :] - centers[near][None], axis=2) - radii[near] * 1.05
                    if d.min() < 0:
                        continue
                leaves.append(Part(mesh, LEAF))
                break
    return leaves
