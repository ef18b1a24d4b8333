"""``report.html``: one page that holds a count against the photos it came from.

Self-contained (the images inline as data URIs, the style and the table's sorting inline; nothing is fetched),
so it opens from disk and can be mailed. It shows the count and its interval, the doubtful instances, the
warnings and parameters, ``instances.png`` when written, and for the :data:`REPORT_VIEWS` masked views that see
the most instances the photo with each counted instance's visible points outlined in its colour and numbered
(dashed: doubtful), beside the same photo with the view's own mask regions outlined, so a person can check
instance by instance that every crop is counted once. The instance table sorts by any column (confidence first).

An instance's points are visible in a view when no point of the environment cloud (which holds the crop) lies
nearer in their pixel by more than :data:`DEPTH_SHARE` of the instance diameter: the front of each crop.
"""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from cropnerf_ns.counting import CountingResult
from cropnerf_ns.data.cameras import Camera
from cropnerf_ns.data.scene import Scene, View
from cropnerf_ns.outputs.count_folder import DOUBTFUL, doubtful_ids, instance_colours, interval_text

REPORT_VIEWS = 6
"""Views shown: those whose masks see the most counted instances."""
PHOTO_WIDTH = 720
"""Width of each shown photo, pixels: the part of the photo that holds the counted instances, scaled (the page
stays a few MB for 1920 px photos)."""
MAX_ZOOM = 3.0
"""That part is enlarged at most this many times (small photos)."""
DEPTH_SHARE = 0.25
"""A point is hidden in a view when the environment lies nearer in its pixel by more than this share of the
instance diameter (the crop's own back half is hidden, a leaf in front of it too)."""
MIN_OUTLINE_POINTS = 3
"""Fewest visible points an instance needs in a view to be outlined there."""


def write_report(
    path: Path, scene: Scene, crop: np.ndarray, env: np.ndarray, result: CountingResult, parameters: dict,
    picture: Path | None = None,
) -> None:
    """Write ``report.html`` for ``result`` (a count of ``crop`` with ``env``, in the frame of ``scene``'s
    transforms.json, with its masked views); ``picture``: an ``instances.png`` to include."""
    views = scene.masked_views
    chosen = _chosen_views(result, len(views))
    diameter = float(np.median([i.diameter for i in result.instances])) if result.instances else 0.0
    colours = _colour_table(result)
    panels = [_view_panel(views[j], crop, env, result.labels, colours, diameter, result) for j in chosen]
    path.write_text(_page(result, parameters, panels, picture, scene), encoding="utf-8")


def _chosen_views(result: CountingResult, num_views: int) -> list[int]:
    """The :data:`REPORT_VIEWS` masked views that see the most instances (ties: the earlier view)."""
    if result.visible_area is None or not num_views:
        return list(range(min(REPORT_VIEWS, num_views)))
    seen = (result.visible_area > 0).sum(axis=1)
    return sorted(np.argsort(-seen, kind="stable")[:REPORT_VIEWS].tolist())


def _colour_table(result: CountingResult) -> dict[int, tuple[int, int, int]]:
    """Instance id -> its colour in ``instances.ply`` (uint8 RGB)."""
    ids = np.array([i.id for i in result.instances], dtype=np.int64)
    rgb = (instance_colours(ids) * 255).round().astype(int) if len(ids) else np.zeros((0, 3), int)
    return {int(i): tuple(int(c) for c in col) for i, col in zip(ids, rgb)}


def visible_points(camera: Camera, crop: np.ndarray, env: np.ndarray, tolerance: float, cell: int) -> np.ndarray:
    """(N,) bool: the crop points in the image with no environment point nearer by more than ``tolerance`` (scene
    units) in their ``cell`` x ``cell`` pixel block."""
    uv, depth = camera.project(crop)
    inside = (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] < camera.height)
    width, height = -(-camera.width // cell), -(-camera.height // cell)
    zbuf = np.full(width * height, np.inf)
    euv, edepth = camera.project(env)
    ein = (edepth > 0) & (euv[:, 0] >= 0) & (euv[:, 1] >= 0) & (euv[:, 0] < camera.width) & (euv[:, 1] < camera.height)
    ecell = (euv[ein, 1] // cell).astype(np.int64) * width + (euv[ein, 0] // cell).astype(np.int64)
    np.minimum.at(zbuf, ecell, edepth[ein])
    out = np.zeros(len(crop), dtype=bool)
    idx = np.flatnonzero(inside)
    pcell = (uv[idx, 1] // cell).astype(np.int64) * width + (uv[idx, 0] // cell).astype(np.int64)
    out[idx] = depth[idx] <= np.minimum(zbuf[pcell], depth[idx]) + tolerance
    return out


def _view_panel(
    view: View, crop: np.ndarray, env: np.ndarray, labels: np.ndarray, colours: dict, diameter: float,
    result: CountingResult,
) -> str:
    """One view's two figures (instances outlined and numbered; the mask's regions) as HTML."""
    camera = view.camera
    pixel_diameter = _pixel_diameter(camera, crop, labels, diameter)
    cell = max(1, round(0.1 * pixel_diameter))
    seen = visible_points(camera, crop, env, DEPTH_SHARE * diameter, cell) & (labels >= 0)
    uv, _ = camera.project(crop[seen])
    x0, y0, x1, y1 = _region(uv, pixel_diameter, camera.width, camera.height)
    scale = min(MAX_ZOOM, PHOTO_WIDTH / (x1 - x0))
    width, height = round((x1 - x0) * scale), round((y1 - y0) * scale)
    image = Image.open(view.image_path).convert("RGB").crop((x0, y0, x1, y1))
    photo = np.asarray(image.resize((width, height), Image.BILINEAR))
    mask = view.load_mask()[y0:y1, x0:x1].astype(np.int32)
    mask = cv2.resize(mask, (width, height), interpolation=cv2.INTER_NEAREST)
    px = np.clip(((uv - [x0, y0]) * scale).astype(np.int64), 0, [width - 1, height - 1])
    ids = labels[seen]
    confidence = {i.id: i.confidence for i in result.instances}
    shapes, numbers = [], []
    radius = max(2, round(0.08 * pixel_diameter * scale))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    for i in np.unique(ids):
        mine = px[ids == i]
        if len(mine) < MIN_OUTLINE_POINTS:
            continue
        blob = np.zeros((height, width), np.uint8)
        blob[mine[:, 1], mine[:, 0]] = 1
        blob = cv2.morphologyEx(cv2.dilate(blob, kernel), cv2.MORPH_CLOSE, kernel)
        contours, _ = cv2.findContours(blob, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        r, g, b = colours[int(i)]
        doubtful = confidence[int(i)] < DOUBTFUL
        dash = ' stroke-dasharray="5 3"' if doubtful else ""
        for contour in contours:
            points = " ".join(f"{x},{y}" for x, y in contour.reshape(-1, 2))
            shapes.append(f'<polygon class="outline" data-id="{i}" points="{points}" stroke="rgb({r},{g},{b})"{dash}/>')
        x, y = np.median(mine, axis=0)
        mark = "?" if doubtful else ""
        numbers.append(
            f'<text class="num" data-id="{i}" x="{x:.0f}" y="{y:.0f}" fill="rgb({r},{g},{b})">{i}{mark}</text>'
        )
    regions = _mask_outlines(mask)
    region_count = len(np.unique(mask[mask > 0]))
    shown = len(numbers)
    left = _svg(photo, shapes + numbers, width, height, f"counted instances in {view.name}")
    right = _svg((photo * 0.75).astype(np.uint8), [regions], width, height, f"mask regions of {view.name}")
    return (
        f'<section class="view"><h3>{html.escape(view.name)}</h3><div class="pair">'
        f"<figure>{left}<figcaption>{shown} counted instances outlined and numbered (dashed, with ?: doubtful)"
        f"</figcaption></figure><figure>{right}<figcaption>the view's mask: {region_count} regions</figcaption>"
        "</figure></div></section>"
    )


def _region(uv: np.ndarray, pad: float, width: int, height: int) -> tuple[int, int, int, int]:
    """The pixel box ``(x0, y0, x1, y1)`` holding ``uv`` with ``pad`` pixels around, within the image (the
    whole image when ``uv`` is empty)."""
    if not len(uv):
        return 0, 0, width, height
    lo = np.floor(uv.min(axis=0) - pad).astype(int)
    hi = np.ceil(uv.max(axis=0) + pad).astype(int)
    x0, y0 = max(0, lo[0]), max(0, lo[1])
    return x0, y0, max(x0 + 1, min(width, hi[0])), max(y0 + 1, min(height, hi[1]))


def _pixel_diameter(camera: Camera, crop: np.ndarray, labels: np.ndarray, diameter: float) -> float:
    """An instance diameter in the view's pixels, at the median depth of the counted points."""
    _, depth = camera.project(crop[labels >= 0])
    depth = depth[depth > 0]
    if not len(depth) or diameter <= 0:
        return 8.0
    return 0.5 * (camera.fx + camera.fy) * diameter / float(np.median(depth))


def _mask_outlines(mask: np.ndarray) -> str:
    """The outlines of a label image's regions (label > 0) as SVG polygons (white)."""
    shapes = []
    for label in np.unique(mask[mask > 0]):
        contours, _ = cv2.findContours((mask == label).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        for contour in contours:
            points = " ".join(f"{x},{y}" for x, y in contour.reshape(-1, 2))
            shapes.append(f'<polygon class="region" points="{points}"/>')
    return "".join(shapes)


def _svg(photo: np.ndarray, elements: list[str], width: int, height: int, label: str) -> str:
    """An inline SVG of ``photo`` (JPEG data URI) with ``elements`` drawn over it."""
    buffer = io.BytesIO()
    Image.fromarray(photo).save(buffer, format="JPEG", quality=82)
    data = base64.b64encode(buffer.getvalue()).decode("ascii")
    return (
        f'<svg viewBox="0 0 {width} {height}" role="img" aria-label="{html.escape(label)}">'
        f'<image href="data:image/jpeg;base64,{data}" width="{width}" height="{height}"/>{"".join(elements)}</svg>'
    )


def _png_data(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(Path(path).read_bytes()).decode("ascii")


STYLE = """
body{font-family:system-ui,sans-serif;margin:1.5em;color:#222;max-width:1500px}
h1{margin-bottom:.2em}.big{font-size:1.6em}.doubt{color:#b00}
.pair{display:flex;gap:1em;flex-wrap:wrap}figure{margin:0;flex:1 1 600px}svg{width:100%;height:auto;display:block}
.outline{fill:none;stroke-width:2.5}.num{font:bold 15px sans-serif;stroke:#000;stroke-width:3px;paint-order:stroke}
.region{stroke:#fff;stroke-width:1;fill:none}
table{border-collapse:collapse;font-size:.9em}td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}
th{cursor:pointer;background:#eee}tr.doubtful td{background:#fde8e8}img.picture{max-width:100%}
.legend{background:#f6f6f6;padding:.5em 1em;border-left:4px solid #888}
"""
SCRIPT = """
window.onerror=function(m){document.body.dataset.errors=(document.body.dataset.errors||"")+m+";";};
document.querySelectorAll("table.sortable th").forEach(function(th,col){
  th.addEventListener("click",function(){
    var body=th.closest("table").tBodies[0],rows=Array.from(body.rows),up=th.dataset.up!=="1";
    rows.sort(function(a,b){var x=parseFloat(a.cells[col].textContent),y=parseFloat(b.cells[col].textContent);
      return up?x-y:y-x;});
    th.dataset.up=up?"1":"0";rows.forEach(function(r){body.appendChild(r);});
  });
});
document.body.dataset.ready="1";
"""


def _page(result: CountingResult, parameters: dict, panels: list[str], picture: Path | None, scene: Scene) -> str:
    doubtful = doubtful_ids(result)
    interval = interval_text(result.count_interval)
    rows = "".join(
        f'<tr class="{"doubtful" if i.confidence < DOUBTFUL else ""}"><td>{i.id}</td><td>{i.confidence:.2f}</td>'
        f"<td>{i.views_seen}</td><td>{i.mean_reliability:.2f}</td><td>{i.num_points}</td><td>{i.diameter:.4g}</td></tr>"
        for i in sorted(result.instances, key=lambda i: (i.confidence, i.id))
    )
    warnings = "".join(f"<li>{html.escape(w)}</li>" for w in result.warnings) or "<li>none</li>"
    params = html.escape(json.dumps(parameters, indent=1, default=str))
    picture_html = f'<h2>The instances in 3D</h2><img class="picture" alt="instances.png" src="{_png_data(picture)}">' \
        if picture is not None and Path(picture).is_file() else ""
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>Count: {result.count}</title><style>{STYLE}</style></head>
<body>
<h1>Count: <span id="count">{result.count}</span></h1>
<p class="big" id="interval">{interval}</p>
<p>{len(doubtful)} of {result.count} instances are doubtful (<span class="doubt">confidence below {DOUBTFUL}</span>):
they came apart, joined a neighbour or vanished when the masked views were resampled.
Scene: {html.escape(str(scene.root))}, {len(scene.masked_views)} masked views.</p>
<div class="legend">Each counted instance has one colour and number, the same in <code>instances.csv</code>,
<code>instances.ply</code> and the viewer. Left: its points that the photo shows, outlined (dashed and marked
<b>?</b> when doubtful). Right: the view's own mask regions. Every crop should carry exactly one number.</div>
<h2>Warnings</h2><ul>{warnings}</ul>
<h2>The views that see the most instances</h2>
{"".join(panels)}
{picture_html}
<h2>Instances</h2><p>Click a column to sort.</p>
<table class="sortable"><thead><tr><th>id</th><th>confidence</th><th>views seen</th><th>mean reliability</th>
<th>points</th><th>diameter</th></tr></thead><tbody>{rows}</tbody></table>
<details><summary>Parameters</summary><pre>{params}</pre></details>
<script>{SCRIPT}</script>
</body></html>
"""
