"""Counting module on small analytic scenes with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from counting_scenes import counting_clouds, render_mask, ring_cameras, sphere_points, wall_points
from cropnerf_ns.counting import VARIANTS, CountingConfig, CountingError, count_instances
from cropnerf_ns.counting.evidence import (
    Evidence, ViewCells, rasterise_view, region_diameters, subcluster_areas,
)
from cropnerf_ns.counting.merge import (
    greedy_additive_contraction,
    partition_objective,
    positive_components,
    signed_affinity,
    signed_label_propagation,
)
from cropnerf_ns.counting.partition import local_spacing, point_spacing
from cropnerf_ns.counting.refine import drop_sparse_instances, resolve_fragments
from cropnerf_ns.counting.raster import Grid, project, splat
from cropnerf_ns.data.cameras import Camera

SPACING = 0.003
RADIUS = 0.03


def _scene(centers, radii, seed=0, n_views=16, walls=(), wall_spacing=0.004, width=160, height=120):
    rng = np.random.default_rng(seed)
    crop = np.concatenate([sphere_points(c, r, SPACING, rng) for c, r in zip(centers, radii)])
    env = [crop] + [wall_points(c, hw, hh, wall_spacing, rng) for c, hw, hh in walls]
    cams = ring_cameras(n_views, 0.6, 0.15, width=width, height_px=height)
    masks = [render_mask(c, centers, radii, walls)[0] for c in cams]
    return crop, np.concatenate(env), cams, masks


def test_project_matches_camera_model_with_distortion():
    cams = ring_cameras(3, 0.6, 0.1, distortion=[0.05, -0.02, 0.001, 0.0, 0.001, -0.002])
    pts = np.random.default_rng(1).uniform(-0.1, 0.1, (500, 3))
    for cam in cams:
        uv, depth = project(cam, pts.astype(np.float32))
        ref_uv, ref_depth = cam.project(pts)
        np.testing.assert_allclose(uv, ref_uv, atol=2e-3)
        np.testing.assert_allclose(depth, ref_depth, rtol=1e-5)


def test_one_sphere_in_k_subclusters_counts_one():
    crop, env, cams, masks = _scene([(0, 0, 0)], [RADIUS])
    for k in (6, 10, 15):
        res = count_instances(crop, env, cams, masks, CountingConfig(variant="both", num_subclusters=k))
        assert res.total_subclusters == k
        assert res.count == 1
    # (the paper's signed label propagation can stop at two communities of one sphere, e.g. K = 10 here:
    # each half's nodes prefer their half, a local optimum; cropnerf+ contracts greedily first)
    res = count_instances(crop, env, cams, masks, CountingConfig())
    assert res.total_subclusters > 6 and res.count == 1
    assert res.instance_diameter == pytest.approx(2 * RADIUS, rel=0.15)
    (inst,) = res.instances
    np.testing.assert_allclose(inst.centroid, 0.0, atol=0.003)
    assert inst.diameter == pytest.approx(2 * RADIUS, rel=0.1)
    assert inst.num_points == len(crop)


def test_two_touching_spheres_with_sometimes_merged_masks_count_two():
    centers, radii = [(0, 0, 0), (2 * RADIUS, 0, 0)], [RADIUS, RADIUS]
    crop, env, cams, masks = _scene(centers, radii, n_views=20)
    merged = [m.copy() for m in masks]
    for j in range(0, len(merged), 3):  # every third view merges the two instances
        merged[j][merged[j] == 2] = 1
    for variant in ("cropnerf+", "full"):
        res = count_instances(crop, env, cams, merged, CountingConfig(variant=variant))
        assert res.num_superclusters == 1
        assert res.count == 2, variant
        # each sphere's points end up (almost) all in one instance
        truth = np.repeat([0, 1], [len(sphere_points(c, r, SPACING, np.random.default_rng(0))) for c, r in zip(centers, radii)])
        for t in (0, 1):
            assert np.bincount(res.labels[truth == t] + 1).max() >= 0.8 * np.sum(truth == t)


def _evidence(crop, env, cams, masks, groups=None, cfg=CountingConfig()):
    groups = np.zeros(len(crop), dtype=np.int64) if groups is None else groups
    clouds = counting_clouds(crop, env, groups, cfg)
    rows = []
    for cam, mask in zip(cams, masks):
        view = rasterise_view(cam, mask, clouds, cfg)
        cells = ViewCells.of(view, region_diameters(view, cfg.boundary_px)[0])
        rows.append(subcluster_areas(cells, groups, clouds.num_subclusters))
    projected = np.array([r[0] for r in rows])
    visible = np.array([r[1] for r in rows])
    return projected, visible, np.array([r[3] for r in rows])


def test_one_raster_per_view_serves_every_partition():
    """The evidence of a partition, read from a view's kept cells, is the definition's on the raster itself."""
    centers, radii = [(0, 0, 0), (2 * RADIUS, 0, 0)], [RADIUS, RADIUS]
    crop, env, cams, masks = _scene(centers, radii, n_views=6, walls=[((0, -0.25, 0), 0.2, 0.12)])
    cfg = CountingConfig()
    clouds = counting_clouds(crop, env, np.zeros(len(crop), np.int64), cfg)
    rng = np.random.default_rng(3)
    partitions = [np.zeros(len(crop), np.int64), (crop[:, 0] > RADIUS).astype(np.int64), rng.integers(0, 7, len(crop))]
    seen_views = 0
    for cam, mask in zip(cams, masks):
        view = rasterise_view(cam, mask, clouds, cfg)
        cells = ViewCells.of(view, region_diameters(view, cfg.boundary_px)[0])
        for sub in partitions:
            n = int(sub.max()) + 1
            projected, visible, label, label_area, _, _ = subcluster_areas(cells, sub, n)
            owner = np.where(view.owner >= 0, sub[np.maximum(view.owner, 0)], -1)
            for s in range(n):
                assert projected[s] == len(np.unique(view.point_cell[sub[view.point] == s]))
                seen = view.visible & (owner == s)
                assert visible[s] == seen.sum()
                under = np.bincount(view.labels[seen], minlength=1)
                under[0] = 0
                assert label_area[s] == under.max() and (label_area[s] == 0 or under[label[s]] == under.max())
        assert visible.sum() == view.visible.sum()
        seen_views += view.visible.any()
    assert seen_views >= 3


def _exact_visibility(cams, walls):
    """Visible fraction of the sphere's silhouette per view, by ray casting."""
    seen = np.array([np.count_nonzero(render_mask(c, [(0, 0, 0)], [RADIUS], walls)[0]) for c in cams])
    whole = np.array([np.count_nonzero(render_mask(c, [(0, 0, 0)], [RADIUS])[0]) for c in cams])
    return seen / whole


def test_sphere_behind_a_wall_has_low_visibility_there():
    walls = [((0, -0.25, 0), 0.2, 0.12)]
    crop, env, cams, masks = _scene([(0, 0, 0)], [RADIUS], walls=walls, n_views=24)
    projected, visible, label_area = _evidence(crop, env, cams, masks)
    v = visible[:, 0] / projected[:, 0]
    exact = _exact_visibility(cams, walls)
    hidden, clear = exact == 0, exact == 1
    assert hidden.sum() >= 3 and clear.sum() >= 12
    assert np.all(v[hidden] < 0.05) and np.all(label_area[hidden, 0] == 0)
    assert np.all(v[clear] > 0.9)  # a few cells hold only back-surface samples (holes in the front)
    assert np.abs(v - exact).max() < 0.15


def test_occlusion_holds_when_the_cloud_is_sparse_relative_to_the_pixels():
    # a wall sampled every 1.2 cm (over 20 px apart at 640x480) still hides the sphere behind it
    walls = [((0, -0.2, 0), 0.2, 0.15)]
    crop, env, cams, masks = _scene([(0, 0, 0)], [RADIUS], walls=walls, wall_spacing=0.012, n_views=24,
                                    width=640, height=480)
    exact = _exact_visibility(cams, walls)
    # views where the wall hides the sphere with a margin of two wall samples (its sampled edge is ragged)
    hidden = _exact_visibility(cams, [(c, hw - 0.024, hh - 0.024) for c, hw, hh in walls]) == 0
    j = int(np.flatnonzero(hidden)[0])
    assert 0.012 * cams[j].fx / 0.45 > 20  # wall samples are more than 20 px apart
    projected, visible, _ = _evidence(crop, env, cams, masks)
    v = visible[:, 0] / projected[:, 0]
    assert hidden.sum() >= 3 and np.all(v[hidden] < 0.02)
    assert np.all(v[exact == 1] > 0.9)  # (the sparse wall's edge is only known to about a sample spacing)
    # bare points, without footprints, cover only a small part of the wall's image
    grid = Grid.for_camera(cams[j], 1.0)
    uv, _ = project(cams[j], env[len(crop):].astype(np.float32))
    ok = np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] < 640) & (uv[:, 1] >= 0) & (uv[:, 1] < 480)
    _, cells_bare, _ = splat(grid, uv[ok], np.zeros(ok.sum()), CountingConfig().max_footprint_cells)
    assert len(np.unique(cells_bare)) < 0.1 * ok.sum() * (0.012 * cams[j].fx / 0.45) ** 2
    # the two footprint caps are what lets the sparse wall hide: with either at 1, the sphere shows through
    for capped in (CountingConfig(max_footprint_cells=1), CountingConfig(footprint_cap=1.0)):
        projected, visible, _ = _evidence(crop, env, cams, masks, cfg=capped)
        assert np.median(visible[hidden, 0] / projected[hidden, 0]) > 0.3


def test_signed_label_propagation_keeps_a_node_with_only_negative_edges_alone():
    a = np.array(
        [
            [0.0, 2.0, 1.5, -1.0],
            [2.0, 0.0, 1.0, -0.5],
            [1.5, 1.0, 0.0, -2.0],
            [-1.0, -0.5, -2.0, 0.0],
        ]
    )
    for seed in range(5):
        labels = signed_label_propagation(a, seed=seed)
        assert labels.tolist() == [0, 0, 0, 1]
    # networkx-style propagation (always join the best neighbour label) would merge node 3
    assert greedy_additive_contraction(a).tolist() == [0, 0, 0, 1]
    assert positive_components(a).tolist() == [0, 0, 0, 1]


def test_signed_label_propagation_terminates_and_improves_the_objective():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(40, 40))
    a = (a + a.T) / 2
    np.fill_diagonal(a, 0)
    lpa = signed_label_propagation(a, seed=1)
    assert partition_objective(a, lpa) > partition_objective(a, np.arange(40))
    gaec = greedy_additive_contraction(a)
    assert partition_objective(a, gaec) > partition_objective(a, np.arange(40))
    # a span limit keeps far-apart nodes in different communities
    pos = np.c_[np.arange(40.0), np.zeros((40, 2))]
    limited = greedy_additive_contraction(a, np.abs(pos[:, None, 0] - pos[None, :, 0]), max_span=3.0)
    for c in np.unique(limited):
        x = pos[limited == c, 0]
        assert x.max() - x.min() <= 3.0
    assert np.array_equal(signed_label_propagation(a, seed=1), lpa)


def test_signed_affinity_formula():
    weight = np.array([[0.5, 1.0, 0.2], [1.0, 1.0, 1.0]])
    label = np.array([[1, 1, 2], [3, 0, 3]])
    a = signed_affinity(weight, label)
    assert a[0, 1] == pytest.approx(0.5 * 1.0)  # view 2: node 1 has no label
    assert a[0, 2] == pytest.approx(-0.5 * 0.2 + 1.0)
    assert a[1, 2] == pytest.approx(-0.2)
    assert np.allclose(a, a.T) and np.all(np.diag(a) == 0)


def test_deterministic_for_a_seed():
    centers, radii = [(0, 0, 0), (2 * RADIUS, 0, 0), (0, 0.15, 0)], [RADIUS] * 3
    crop, env, cams, masks = _scene(centers, radii)
    for variant in ("full", "cropnerf+"):
        a = count_instances(crop, env, cams, masks, CountingConfig(variant=variant, seed=4))
        b = count_instances(crop, env, cams, masks, CountingConfig(variant=variant, seed=4))
        assert a.count == b.count == 3
        assert np.array_equal(a.labels, b.labels)


def test_scale_invariance_of_parameters():
    # the same scene ten times larger counts the same once the normalisation scale says so
    crop, env, cams, masks = _scene([(0, 0, 0), (2 * RADIUS, 0, 0)], [RADIUS, RADIUS])
    big = [Camera(c.fx, c.fy, c.cx, c.cy, c.width, c.height, np.diag([1, 1, 1, 1]) @ _scaled_pose(c, 10.0)) for c in cams]
    small = count_instances(crop, env, cams, masks, CountingConfig(variant="full"), normalisation_scale=1.0)
    large = count_instances(10 * crop, 10 * env, big, masks, CountingConfig(variant="full"), normalisation_scale=0.1)
    assert small.count == large.count == 2
    assert large.instances[0].diameter == pytest.approx(10 * small.instances[0].diameter, rel=1e-3)


def _scaled_pose(camera: Camera, factor: float) -> np.ndarray:
    c2w = camera.camera_to_world.copy()
    c2w[:3, 3] *= factor
    return c2w


def test_masks_are_loaded_lazily_one_view_at_a_time():
    crop, env, cams, masks = _scene([(0, 0, 0)], [RADIUS], n_views=8)
    live, peak, calls = [0], [0], [0]

    class Tracked(np.ndarray):
        def __del__(self):
            live[0] -= 1

    def loader(m):
        def load():
            calls[0] += 1
            live[0] += 1
            peak[0] = max(peak[0], live[0])
            return m.view(Tracked)
        return load

    res = count_instances(crop, env, cams, [loader(m) for m in masks], CountingConfig(variant="full"))
    assert res.count == 1 and calls[0] == len(masks)
    assert peak[0] <= 3  # the current view and the one being prefetched


def test_bad_inputs():
    crop, env, cams, masks = _scene([(0, 0, 0)], [RADIUS], n_views=4)
    bad = crop.copy()
    bad[5, 1] = np.nan
    with pytest.raises(CountingError, match="NaN"):
        count_instances(bad, env, cams, masks)
    with pytest.raises(CountingError, match="NaN"):
        count_instances(crop, np.vstack([env, [np.inf, 0, 0]]), cams, masks)
    with pytest.raises(CountingError, match="must match the image size"):
        count_instances(crop, env, cams, [m[:-1] for m in masks])
    with pytest.raises(CountingError, match="projects into none"):
        count_instances(crop + 100.0, env + 100.0, cams, masks)
    with pytest.raises(CountingError, match="one mask per camera"):
        count_instances(crop, env, cams, masks[:2])
    with pytest.warns(UserWarning, match="empty"):
        res = count_instances(np.zeros((0, 3)), env, cams, masks)
    assert res.count == 0 and res.instances == ()
    scattered = np.random.default_rng(0).uniform(-1, 1, (50, 3))
    with pytest.warns(UserWarning, match="outlier"):
        res = count_instances(scattered, env, cams, masks)
    assert res.count == 0 and np.all(res.labels == -1)
    with pytest.raises(ValueError, match="unknown variant"):
        CountingConfig(variant="nope")


def test_footprints_are_capped_by_the_config_not_by_hidden_constants():
    rng = np.random.default_rng(0)
    grid_pts = np.stack(np.meshgrid(np.arange(40), np.arange(40), [0.0]), axis=-1).reshape(-1, 3) * 0.01
    cloud = np.concatenate([grid_pts, [[5.0, 5.0, 5.0]]])  # a dense sheet and one far floater
    spacing = point_spacing(cloud)
    for cap in (2.0, 8.0):
        local = local_spacing(cloud, spacing, cap)
        assert local[-1] == pytest.approx(cap * spacing, rel=1e-5), "the floater's spacing is the cap"
        assert np.median(local[:-1]) < 1.5 * spacing
    camera = Camera(fx=100.0, fy=100.0, cx=50.0, cy=50.0, width=100, height=100, camera_to_world=np.eye(4))
    grid = Grid.for_camera(camera, 1.0)
    uv = np.array([[50.0, 50.0]]) + rng.uniform(-0.4, 0.4, (1, 2))
    for cap in (2, 5):
        _, cells, dist = splat(grid, uv, np.array([30.0]), cap)
        assert dist.max() <= cap and len(cells) == pytest.approx(np.pi * cap**2, rel=0.35)


def test_instances_holding_a_sliver_of_the_median_instances_points_are_not_counted():
    # three crops of 6 cm and a fourth of 1.8 cm, masked like the others (a floater or shred of a NeRF cloud
    # reads so: the masks keep it, its points are few): about 110 points against 1250 each, under 0.1 of them
    radii = [RADIUS, RADIUS, RADIUS, 0.009]
    centers = [(0, 0, 0), (0.1, 0, 0), (-0.1, 0.02, 0), (0, 0.1, 0.02)]
    rng = np.random.default_rng(0)
    parts = [sphere_points(c, r, SPACING, rng) for c, r in zip(centers, radii)]
    assert len(parts[3]) < 0.1 * len(parts[0])
    crop = np.concatenate(parts)
    cams = ring_cameras(16, 0.6, 0.15, width=160, height_px=120)
    masks = [render_mask(c, centers, radii, ())[0] for c in cams]
    assert count_instances(crop, crop, cams, masks, CountingConfig(min_instance_points=1e-6)).count == 4
    result = count_instances(crop, crop, cams, masks, CountingConfig())
    assert result.count == 3
    assert (result.labels[-len(parts[3]):] == -1).mean() > 0.9
    # a crop of 2.4 cm (201 points, 0.16 of the median) is counted
    radii[3] = 0.012
    crop = np.concatenate([sphere_points(c, r, SPACING, rng) for c, r in zip(centers, radii)])
    masks = [render_mask(c, centers, radii, ())[0] for c in cams]
    assert count_instances(crop, crop, cams, masks, CountingConfig()).count == 4


def test_drop_sparse_instances_keeps_the_other_instances_and_the_unlabelled_points():
    labels = np.repeat([0, 1, 2, -1, 3], [100, 90, 5, 3, 120])
    out = drop_sparse_instances(labels, 0.1)
    assert set(np.unique(out)) == {-1, 0, 1, 3}
    assert (out == -1).sum() == 8
    assert np.array_equal(drop_sparse_instances(np.full(4, -1), 0.1), np.full(4, -1))


def test_adjacent_communities_join_unless_the_masks_disagree_beyond_the_floor():
    """Two halves of a crop with a trace of disagreement (a rim cell under a neighbour's label) join; halves
    with real evidence against each other stay apart; a floor of 0 is the old rule (any negative sum splits)."""
    n = 6
    centroids = np.c_[np.arange(n) * 0.3, np.zeros(n), np.zeros(n)]  # one diameter is 1; span 1.5 < max_span
    local = np.repeat([0, 1], 3)
    ones = np.full((1, n), 100, dtype=np.int32)
    evidence = Evidence(projected=ones, visible=ones, label=np.ones((1, n), dtype=np.int32), label_area=ones,
                        region_area=np.full((1, n), 600, dtype=np.int32),
                        region_diameter=np.ones((1, n), dtype=np.float32), cell_size=np.array([0.1]))

    def joined(per_pair: float, floor: float) -> int:
        affinity = np.where(local[:, None] == local[None], 1.0, per_pair)
        np.fill_diagonal(affinity, 0.0)
        dist = np.linalg.norm(centroids[:, None] - centroids[None], axis=2)
        out = resolve_fragments(local.copy(), np.arange(n), evidence, affinity, dist, 1.0, 1.0,
                                CountingConfig(min_disagreement=floor))
        return len(np.unique(out[out >= 0]))

    assert joined(-0.001, 0.005) == 1
    assert joined(-0.02, 0.005) == 2
    assert joined(-0.001, 0.0) == 2
    assert joined(0.0, 0.0) == 1


def test_every_variant_has_one_strategy_and_only_cropnerf_plus_reads_the_size():
    from cropnerf_ns.counting.variants import STRATEGIES

    assert set(STRATEGIES) == set(VARIANTS)
    assert [v for v, s in STRATEGIES.items() if s.sized] == ["cropnerf+"]
    assert STRATEGIES["full"].partition is not STRATEGIES["both"].partition  # label propagation, not components
    assert STRATEGIES["full"].votes is STRATEGIES["both"].votes  # both weigh votes by r = v c
