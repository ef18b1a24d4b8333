"""The rasteriser's fast paths give exactly what their plain definitions give."""

from __future__ import annotations

import numpy as np

from counting_scenes import counting_clouds, render_mask, ring_cameras, sphere_points, wall_points
from cropnerf_ns.counting import CountingConfig
from cropnerf_ns.counting import evidence
from cropnerf_ns.counting.evidence import _square_max, rasterise_view
from cropnerf_ns.counting.raster import Grid, cell_order, splat


def test_cell_order_is_a_stable_argsort():
    rng = np.random.default_rng(0)
    for high in (5, 70_000, 2**31):
        cells = rng.integers(0, high, 20_000)
        np.testing.assert_array_equal(cell_order(cells), np.argsort(cells, kind="stable"))


def test_square_max_is_the_maximum_over_the_clipped_square():
    rng = np.random.default_rng(1)
    values = rng.normal(size=(37, 53)).astype(np.float32)
    values[rng.random(values.shape) < 0.5] = -np.inf
    centre = rng.uniform(-10, 63, (3000, 2)).astype(np.float32)
    radius = rng.uniform(0, 40, 3000).astype(np.float32)
    centre[:5] = np.nan
    got = _square_max(values, centre, radius, levels=5)
    for k in range(len(centre)):
        if not np.isfinite(centre[k]).all():
            assert got[k] == np.inf
            continue
        x0, x1 = np.floor(centre[k, 0] - radius[k]), np.floor(centre[k, 0] + radius[k]) + 1
        y0, y1 = np.floor(centre[k, 1] - radius[k]), np.floor(centre[k, 1] + radius[k]) + 1
        rows = slice(int(np.clip(y0, 0, 37)), int(np.clip(y1, 0, 37)))
        cols = slice(int(np.clip(x0, 0, 53)), int(np.clip(x1, 0, 53)))
        block = values[rows, cols]
        truth = block.max() if block.size else -np.inf
        if not block.size:
            assert got[k] == -np.inf
        assert got[k] >= truth  # never below the maximum: a caller keeping what may lie in front keeps it
        sides = (rows.stop - rows.start, cols.stop - cols.start)
        if max(sides) <= 2**4 and abs(sides[0] - sides[1]) <= 1:
            assert got[k] == truth  # and exact wherever the table reaches
    assert np.isfinite(got[np.isfinite(centre).all(axis=1)]).mean() > 0.1


def _splat_by_definition(grid, uv, radius_cells, max_radius_cells):
    """Each point's covered cells, one point at a time: its own cell and the cells whose centre is within reach."""
    points, cells, dists = [], [], []
    for i, (u, v) in enumerate(uv):
        x, y = u / grid.cell, v / grid.cell
        col, row = int(np.floor(x)), int(np.floor(y))
        radius = np.float32(min(radius_cells[i], max_radius_cells))
        reach = int(np.ceil(radius))
        for dy in range(-reach, reach + 1):
            for dx in range(-reach, reach + 1):
                c, w = col + dx, row + dy
                d2 = (c + 0.5 - np.float64(x)) ** 2 + (w + 0.5 - np.float64(y)) ** 2
                if (d2 <= np.float64(radius) ** 2 or (dx == 0 and dy == 0)) and 0 <= c < grid.width and 0 <= w < grid.height:
                    points.append(i)
                    cells.append(w * grid.width + c)
                    dists.append(np.sqrt(d2))
    return np.array(points), np.array(cells), np.array(dists, dtype=np.float32)


def test_splat_matches_its_definition_at_the_borders_too():
    rng = np.random.default_rng(2)
    grid = Grid(cell=2.0, width=30, height=20)
    uv = rng.uniform(-1, 61, (300, 2)).astype(np.float32)
    uv = uv[(uv[:, 0] >= 0) & (uv[:, 0] < 60) & (uv[:, 1] >= 0) & (uv[:, 1] < 40)]
    radius = rng.uniform(0, 5, len(uv)).astype(np.float32)
    got = splat(grid, uv, radius, 4.0)
    want = _splat_by_definition(grid, uv, radius, 4.0)
    order_got = np.lexsort((got[1], got[0]))
    order_want = np.lexsort((want[1], want[0]))
    np.testing.assert_array_equal(got[0][order_got], want[0][order_want])
    np.testing.assert_array_equal(got[1][order_got], want[1][order_want])
    np.testing.assert_array_equal(got[2][order_got], want[2][order_want])


def test_culling_the_environment_changes_no_visibility(monkeypatch):
    """Blocks behind every crop they could cover are not projected, and every view's raster is what the whole
    environment cloud gives (one block holding everything culls nothing)."""
    rng = np.random.default_rng(3)
    centers, radii = [(0, 0, 0), (0.07, 0.02, 0.01), (-0.05, 0.05, -0.02)], [0.03, 0.025, 0.03]
    # a leaf a centimetre in front of a crop, one farther off, and a wall behind everything
    walls = [((0.01, -0.04, 0), 0.02, 0.015), ((0, -0.12, 0), 0.08, 0.06), ((0.05, 0.2, 0), 0.3, 0.2)]
    crop = np.concatenate([sphere_points(c, r, 0.003, rng) for c, r in zip(centers, radii)])
    env = np.concatenate([crop] + [wall_points(c, hw, hh, 0.004, rng) for c, hw, hh in walls])
    cams = ring_cameras(12, 0.6, 0.15, width=320, height_px=240)
    config = CountingConfig()
    projected: list[int] = []
    project = evidence.project

    def counting(camera, points):
        projected.append(len(points))
        return project(camera, points)

    monkeypatch.setattr(evidence, "project", counting)
    groups = np.zeros(len(crop), np.int64)
    culled = [counting_clouds(crop, env, groups, config, block_spacings) for block_spacings in (2, 16)]
    whole = counting_clouds(crop, env, groups, config, 1e6)
    for cam in cams:
        mask = render_mask(cam, centers, radii, walls)[0]
        ref = rasterise_view(cam, mask, whole, config)
        for clouds in culled:
            projected.clear()
            view = rasterise_view(cam, mask, clouds, config)
            np.testing.assert_array_equal(view.visible, ref.visible)
            np.testing.assert_array_equal(view.owner, ref.owner)
            assert projected[-1] < len(env)  # something was culled
