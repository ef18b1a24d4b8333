"""Make the README's screenshots of ``report.html`` and, given a trained run, of the viewer's count overlay.

    python docs/make_screenshots.py                                        # docs/images/report.png
    python docs/make_screenshots.py --load-config outputs/.../config.yml   # also docs/images/viewer.png
    python docs/make_screenshots.py --viewer-only --load-config outputs/.../config.yml

The report: ``cropnerf-synth``'s default cotton plant with moderate mask noise (generated into ``--work-dir``),
counted in points mode from its ground-truth surface clouds with ``ns-cropcount``, and ``report.html`` rendered
by headless Chromium (Debian's ``chromium``).

The viewer: ``ns-cropcount --load-config`` counts the run into its default count folder (``<run>/cropcount``,
which the viewer draws; kept when newer than the checkpoint), ``ns-viewer --load-config`` is started on it from
the folder above the run's ``outputs/`` (config.yml's paths are relative to it), and its web client (viser,
WebGL) is opened by headless Chromium with its software WebGL (SwiftShader) and driven through the DevTools
protocol (``websockets``, which viser already needs): the training cameras hidden, the first view turned
round the plant and drawn back from it if asked (``--turn``, ``--zoom-out``), the panel's *Fast* picked, the panel scrolled to the count's line, and the picture taken once nerfstudio has
rendered at least :data:`MIN_RENDER_WIDTH` pixels across (a CPU model renders slowly) or after ``--wait``
seconds. Both images are scaled down to :data:`WIDTH` pixels.
"""

from __future__ import annotations

import argparse
import base64
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

from PIL import Image

REPO = Path(__file__).resolve().parents[1]
WIDTH = 1000
"""Width of the committed screenshots, pixels."""
VIEWER_SIZE = (1400, 1000)
"""Browser viewport of the viewer's screenshot, pixels (tall enough for the panel's count line)."""
MIN_RENDER_WIDTH = 250
"""Pixels across of nerfstudio's render (its panel's *Resolution*) that the viewer's screenshot waits for: the
panel's *Fast* (render at most 256 pixels) is picked, since a CPU model's render at the default 512 takes longer
than the client's camera updates leave it (each update restarts it, at the lowest resolution)."""


def chromium() -> str:
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found is None:
        sys.exit("error: chromium not found; install it (Debian: apt-get install chromium) and run this again")
    return found


def screenshot(url: str, out: Path, size: tuple[int, int], wait_ms: int = 0, webgl: bool = False) -> None:
    """Headless Chromium's screenshot of ``url`` at ``size`` (after ``wait_ms`` of virtual time), scaled to
    :data:`WIDTH` and written to ``out`` as a palette PNG."""
    raw = out.with_suffix(".raw.png")
    command = [chromium(), "--headless", "--no-sandbox", "--hide-scrollbars", "--no-first-run",
               f"--window-size={size[0]},{size[1]}", f"--screenshot={raw}"]
    command += ["--use-angle=swiftshader", "--enable-unsafe-swiftshader"] if webgl else ["--disable-gpu"]
    if wait_ms:
        command.append(f"--virtual-time-budget={wait_ms}")
    subprocess.run([*command, url], check=True, capture_output=True, timeout=180)
    image = Image.open(raw).convert("RGB")
    image = image.resize((WIDTH, round(image.height * WIDTH / image.width)), Image.LANCZOS)
    image.quantize(colors=128, method=Image.Quantize.MEDIANCUT).save(out, optimize=True)
    raw.unlink()


def report_screenshot(work: Path, out: Path) -> None:
    from cropnerf_ns.synthetic import SceneConfig, generate_scene

    scene = work / "cotton-moderate"
    if not (scene / "ground_truth.json").is_file():
        generate_scene(scene, SceneConfig(mask_noise="moderate"), overwrite=True)
    count = work / "cotton-moderate-count"
    subprocess.run(
        ["ns-cropcount", "--data", str(scene), "--crop-cloud", str(scene / "ground_truth" / "crop_points.ply"),
         "--env-cloud", str(scene / "ground_truth" / "scene_points.ply"), "--output-dir", str(count), "--picture"],
        check=True,
    )
    screenshot((count / "report.html").as_uri(), out, (1400, 1500))


def training_folder(config: Path) -> Path:
    """The folder a run was trained from: the one above the ``outputs`` folder holding its config.yml."""
    for parent in config.absolute().parents:
        if parent.name == "outputs":
            return parent.parent
    sys.exit(f"error: {config} is not inside an outputs/ folder; give the config.yml that ns-train wrote")


class DevTools:
    """A page of headless Chromium (SwiftShader WebGL) driven through the DevTools protocol; keeps the console's
    errors and warnings."""

    def __init__(self, size: tuple[int, int], profile: Path) -> None:
        from websockets.sync.client import connect

        self.browser = subprocess.Popen(
            [chromium(), "--headless", "--no-sandbox", "--hide-scrollbars", "--no-first-run", "--use-angle=swiftshader",
             "--enable-unsafe-swiftshader", f"--window-size={size[0]},{size[1]}", "--remote-debugging-port=0",
             f"--user-data-dir={profile}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + 60
        while not (port_file.is_file() and port_file.read_text().strip()):
            if time.monotonic() > deadline or self.browser.poll() is not None:
                sys.exit("error: headless chromium did not start its DevTools endpoint")
            time.sleep(0.2)
        port = port_file.read_text().split()[0]
        pages = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list"))
        self.socket = connect(next(t for t in pages if t["type"] == "page")["webSocketDebuggerUrl"], max_size=2**28)
        self.messages: list[str] = []
        self._id = 0
        for method in ("Page.enable", "Runtime.enable", "Log.enable"):
            self.call(method)
        self.call("Emulation.setDeviceMetricsOverride", width=size[0], height=size[1], deviceScaleFactor=1,
                  mobile=False)

    def _note(self, message: dict) -> None:
        if message.get("method") == "Runtime.consoleAPICalled" and message["params"]["type"] in ("error", "warning"):
            args = message["params"]["args"]
            self.messages.append(" ".join(str(a.get("value", a.get("description", ""))) for a in args))
        elif message.get("method") == "Runtime.exceptionThrown":
            self.messages.append(message["params"]["exceptionDetails"].get("text", "exception"))
        elif message.get("method") == "Log.entryAdded" and message["params"]["entry"]["level"] == "error":
            self.messages.append(message["params"]["entry"]["text"] + " " + message["params"]["entry"].get("url", ""))

    def call(self, method: str, **params: object) -> dict:
        """Send one DevTools command and return its result (events meanwhile are noted)."""
        self._id += 1
        self.socket.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            message = json.loads(self.socket.recv(timeout=120))
            if message.get("id") == self._id:
                if "error" in message:
                    sys.exit(f"error: chromium's {method}: {message['error']}")
                return message.get("result", {})
            self._note(message)

    def evaluate(self, expression: str) -> object:
        return self.call("Runtime.evaluate", expression=expression, returnByValue=True).get("result", {}).get("value")

    def idle(self, seconds: float) -> None:
        """Let the page run for ``seconds``, noting its console."""
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                self._note(json.loads(self.socket.recv(timeout=left)))
            except TimeoutError:
                pass

    def close(self) -> None:
        self.socket.close()
        self.browser.terminate()
        self.browser.wait(timeout=30)


PANEL_TEXT = "document.body.innerText"
CLICK_BUTTON = """(() => {{ const b = [...document.querySelectorAll('button')].find(e => e.innerText.trim() === {0});
  if (b) b.click(); return !!b; }})()"""
SHOW_COUNT_LINE = """(() => { const e = [...document.querySelectorAll('input')].find(e => e.value.startsWith('Count: '));
  if (e) e.scrollIntoView({block: 'center'}); return e ? e.value : null; })()"""
"""The count overlay's status field (a read-only text input of the panel): into view, its whole line returned."""


def drag(page: DevTools, start: tuple[float, float], end: tuple[float, float], button: str = "left") -> None:
    """Drag the mouse over the viewer's canvas (orbit with the left button), in 20 steps."""
    page.call("Input.dispatchMouseEvent", type="mousePressed", x=start[0], y=start[1], button=button, clickCount=1)
    for step in range(1, 21):
        x, y = (start[i] + (end[i] - start[i]) * step / 20 for i in (0, 1))
        page.call("Input.dispatchMouseEvent", type="mouseMoved", x=x, y=y, button=button)
        page.idle(0.05)
    page.call("Input.dispatchMouseEvent", type="mouseReleased", x=end[0], y=end[1], button=button, clickCount=1)


def viewer_screenshot(config: Path, work: Path, out: Path, port: int, wait_s: float, turn: int, zoom_out: int) -> None:
    """Count the run into its default count folder, start ``ns-viewer`` on it and screenshot its web client."""
    folder = training_folder(config)
    config = config.absolute()
    count = config.parent / "cropcount" / "count.json"
    checkpoints = sorted((config.parent / "nerfstudio_models").glob("step-*.ckpt"))
    if not checkpoints:
        sys.exit(f"error: {config}: no checkpoint in nerfstudio_models/; train the run first")
    if not (count.is_file() and count.stat().st_mtime > checkpoints[-1].stat().st_mtime):
        subprocess.run(["ns-cropcount", "--load-config", str(config)], cwd=folder, check=True)
    log = work / "viewer.log"
    with log.open("w") as stream:
        viewer = subprocess.Popen(["ns-viewer", "--load-config", str(config), "--viewer.websocket-port", str(port)],
                                  cwd=folder, stdout=stream, stderr=subprocess.STDOUT)
    page = None
    try:
        deadline = time.monotonic() + 600  # loading torch, nerfstudio and the model
        while True:
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}", timeout=5)
                break
            except (urllib.error.URLError, ConnectionError, TimeoutError):
                if viewer.poll() is not None or time.monotonic() > deadline:
                    sys.exit(f"error: ns-viewer did not serve http://127.0.0.1:{port}; see {log}")
                time.sleep(2)
        page = DevTools(VIEWER_SIZE, Path(tempfile.mkdtemp(prefix="chromium-", dir=work)))
        page.call("Page.navigate", url=f"http://127.0.0.1:{port}")
        deadline = time.monotonic() + 180
        while "Hide Train Cams" not in (page.evaluate(PANEL_TEXT) or ""):  # the client has the viewer's panel
            if time.monotonic() > deadline:
                sys.exit(f"error: the viewer's web client did not connect to ns-viewer in 3 min; see {log}")
            page.idle(2)
        page.idle(5)  # and the scene
        page.evaluate(CLICK_BUTTON.format(json.dumps("Hide Train Cams")))
        page.evaluate(CLICK_BUTTON.format(json.dumps("Fast")))
        canvas = (VIEWER_SIZE[0] * 0.4, VIEWER_SIZE[1] * 0.55)
        if turn:
            drag(page, canvas, (canvas[0] + turn, canvas[1]))
        for _ in range(zoom_out):  # back from the plant
            page.call("Input.dispatchMouseEvent", type="mouseWheel", x=canvas[0], y=canvas[1], deltaX=0, deltaY=120)
            page.idle(0.3)
        deadline = time.monotonic() + wait_s
        width = 0
        while time.monotonic() < deadline:
            page.idle(5)
            found = re.search(r"Resolution: (\d+)\D(\d+)px", page.evaluate(PANEL_TEXT) or "")
            width = int(found.group(1)) if found else 0
            print(f"viewer: nerfstudio renders {width} px across", flush=True)
            if width >= MIN_RENDER_WIDTH:
                page.idle(5)  # the frame reaches the canvas
                break
        line = page.evaluate(SHOW_COUNT_LINE)
        if line is None:
            sys.exit(f"error: the viewer's panel shows no count line; is {config.parent / 'cropcount'} a count"
                     f" folder? See {log}")
        raw = out.with_suffix(".raw.png")
        raw.write_bytes(base64.b64decode(page.call("Page.captureScreenshot", format="png")["data"]))
        image = Image.open(raw).convert("RGB")
        image = image.resize((WIDTH, round(image.height * WIDTH / image.width)), Image.LANCZOS)
        image.quantize(colors=192, method=Image.Quantize.MEDIANCUT).save(out, optimize=True)
        raw.unlink()
        print(f"viewer: {line}; nerfstudio rendered {width} px across")
        if page.messages:
            print(f"viewer: the page logged {len(page.messages)} console errors or warnings, e.g.:")
            for message in dict.fromkeys(page.messages):
                print(f"  {message[:200]}")
    finally:
        if page is not None:
            page.close()
        viewer.terminate()
        viewer.wait(timeout=30)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work-dir", type=Path, default=Path("/tmp/cropnerf-screenshots"))
    parser.add_argument("--out-dir", type=Path, default=REPO / "docs" / "images")
    parser.add_argument("--load-config", type=Path, help="a trained run's config.yml: also the viewer's screenshot")
    parser.add_argument("--viewer-only", action="store_true", help="only the viewer's screenshot")
    parser.add_argument("--port", type=int, default=7077, help="the viewer's port")
    parser.add_argument("--wait", type=float, default=300,
                        help="seconds the viewer's screenshot waits at most for nerfstudio's render")
    parser.add_argument("--turn", type=int, default=0, help="pixels to drag the viewer's first view round the plant")
    parser.add_argument("--zoom-out", type=int, default=0, help="mouse-wheel steps back from the viewer's first view")
    args = parser.parse_args()
    if args.viewer_only and not args.load_config:
        parser.error("--viewer-only needs --load-config")
    args.work_dir.mkdir(parents=True, exist_ok=True)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    if not args.viewer_only:
        report_screenshot(args.work_dir, args.out_dir / "report.png")
    if args.load_config:
        viewer_screenshot(args.load_config, args.work_dir, args.out_dir / "viewer.png", args.port, args.wait,
                          args.turn, args.zoom_out)
    print(f"wrote {args.out_dir}")


if __name__ == "__main__":
    main()
