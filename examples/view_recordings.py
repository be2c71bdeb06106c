"""Check the commands' recordings in rerun's web viewer, in a real (headless) browser.

For each command below, this script writes its recording (``usba-ctrl <command> ... --log``),
serves the file and rerun's web viewer on 127.0.0.1, and opens the viewer in headless Chromium
(Debian's ``chromium`` package, software WebGL) driven by Playwright. It waits until the viewer
reports the recording loaded (its viewer-control API: nothing loading, a recording with
timelines), moves the time cursor to the end of the timeline, and screenshots the default
layout; then, for every view of the blueprint (``usba-ctrl inspect --json``), it shows that
view alone (on the timeline its data are on) and screenshots it. A view with nothing drawn in
it (no coloured pixel in a plot or the 2-D view, no text in a text view) fails the check.

    pip install -e '.[browser]'          # Playwright; never `playwright install`
    apt-get install chromium             # the browser it drives
    python examples/view_recordings.py --out shots [--docs docs/img] [--commands solve,discover]

Prints one JSON object (per command: its screenshots, the ink found in each view and the
viewer's own warnings) and exits
1 if a view is empty or a recording does not load. ``--docs DIR`` also writes the small PNGs of
docs/recordings.md: every plot of ``discover``, the summary of ``solve``, a grasp. The opt-in
test ``USBA_CTRL_BROWSER=1 pytest tests/test_recording.py -m slow -k browser`` runs it.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import functools
import json
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.parse
from collections.abc import Iterator
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Any

SAMPLE = str(resources.files("usba_ctrl") / "data" / "sample_log.csv")
COMMANDS: dict[str, list[str]] = {
    "solve": ["solve", "--pressure-kpa", "12", "--contact-dy-mm", "60"],
    "inverse": ["inverse", "--target-y-mm", "200"],
    "predict": ["predict", SAMPLE],
    "identify": ["identify", SAMPLE],
    "discover": ["discover", SAMPLE, "--no-report"],
    "compare": ["compare", SAMPLE],
    "grasp": ["grasp", "--pressure-kpa", "12", "--nodes", "40"],
    "grasp_table": ["grasp", "--table", "{out}/grasp_table.csv", "--radii-mm", "60,75,90", "--table-step-kpa", "5",
                    "--nodes", "40"],
}
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--use-gl=angle", "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
VIEWPORT = {"width": 1600, "height": 900}
LOAD_TIMEOUT_S = 120.0
SETTLE_S = 3.0
"""How long a software-rendered viewer is given to draw a new layout [s]."""
MIN_COLOUR_PX = 100
MIN_TEXT_PX = 1500
_JS_CONTROL = """async (bytes) => {
  try { return Array.from(await window._handle.viewer_control(new Uint8Array(bytes))); }
  catch (e) { return "error: " + e; } }"""


# ---------------------------------------------------------------- the viewer-control API (protobuf)
# The web viewer's `viewer_control` takes and returns rerun's `ViewerControlRequest` /
# `ViewerControlResponse` (rerun/v1alpha1/viewer_control.proto); the few fields used here:
GET_VIEWER_LOGS, GET_VIEWER_STATE, RUN_COMMAND, GET_BLUEPRINT, SET_BLUEPRINT = 2, 3, 11, 12, 14


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _field(num: int, payload: bytes) -> bytes:
    return _varint(num << 3 | 2) + _varint(len(payload)) + payload


def _decode(buf: bytes) -> dict[int, list[Any]]:
    """Protobuf wire format → field number → values (length-delimited ones as bytes)."""
    out: dict[int, list[Any]] = {}
    i = 0

    def varint() -> int:
        nonlocal i
        v = shift = 0
        while True:
            b = buf[i]
            i += 1
            v |= (b & 0x7F) << shift
            shift += 7
            if not b & 0x80:
                return v

    while i < len(buf):
        key = varint()
        kind = key & 7
        if kind == 0:
            value: Any = varint()
        elif kind == 2:
            n = varint()
            value, i = buf[i:i + n], i + n
        elif kind in (1, 5):
            n = 8 if kind == 1 else 4
            value, i = buf[i:i + n], i + n
        else:
            raise ValueError(f"protobuf wire type {kind}")
        out.setdefault(key >> 3, []).append(value)
    return out


class Viewer:
    """One page of rerun's web viewer, driven through ``window._handle.viewer_control``."""

    def __init__(self, page: Any) -> None:
        self.page = page

    def control(self, field: int, payload: bytes = b"") -> bytes:
        r = self.page.evaluate(_JS_CONTROL, list(_field(field, payload)))
        if isinstance(r, str):
            raise RuntimeError(f"viewer control {field}: {r}")
        return _decode(bytes(r))[field][0]

    def loaded(self) -> bool:
        """Nothing loading, and a recording with a timeline."""
        state = _decode(self.control(GET_VIEWER_STATE))
        recordings = [_decode(r) for r in state.get(3, [])]
        return not state.get(7) and any(r.get(2) for r in recordings)

    def warnings(self) -> list[str]:
        """The viewer's own WARN and ERROR log lines so far."""
        entries = [_decode(e) for e in _decode(self.control(GET_VIEWER_LOGS)).get(1, [])]
        return [f"{e[2][0].decode()}: {e[4][0].decode()}" for e in entries
                if e.get(2, [b""])[0] in (b"WARN", b"ERROR") and b"web backend" not in e.get(4, [b""])[0]]

    def run_command(self, command: str) -> None:
        self.control(RUN_COMMAND, _field(1, command.encode()))

    def blueprint(self) -> dict[str, Any]:
        return json.loads(_decode(self.control(GET_BLUEPRINT))[2][0].decode())

    def set_blueprint(self, bp: dict[str, Any]) -> None:
        self.control(SET_BLUEPRINT, _field(2, json.dumps(bp).encode()))


# ---------------------------------------------------------------- serving


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def _file_server(directory: Path) -> Iterator[int]:
    """Serve ``directory`` over HTTP on 127.0.0.1 (with CORS, for the viewer on another port)."""

    class Handler(SimpleHTTPRequestHandler):
        def end_headers(self) -> None:
            self.send_header("Access-Control-Allow-Origin", "*")
            super().end_headers()

        def log_message(self, *args: Any) -> None:
            pass

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Handler, directory=str(directory)))
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    try:
        yield int(httpd.server_port)
    finally:
        httpd.shutdown()
        httpd.server_close()


# ---------------------------------------------------------------- checking a recording


def write_recording(name: str, out: Path) -> tuple[Path, dict[str, Any]]:
    """Run the command with ``--log`` and ``--json``; the recording and its ``inspect --json``."""
    rrd = out / f"{name}.rrd"
    argv = [a.replace("{out}", str(out)) for a in COMMANDS[name]]
    cli = [sys.executable, "-m", "usba_ctrl.cli"]
    res = subprocess.run(cli + argv + ["--log", str(rrd), "--json"], capture_output=True, text=True, timeout=900)
    if res.returncode != 0:
        raise RuntimeError(f"usba-ctrl {' '.join(argv)} failed: {res.stderr.strip()[-500:]}")
    said = json.loads(res.stdout).get("recording")
    if said != str(rrd):
        raise RuntimeError(f"usba-ctrl {argv[0]} --json says recording {said!r}, not {rrd}")
    res = subprocess.run(cli + ["inspect", str(rrd), "--json"], capture_output=True, text=True, timeout=300, check=True)
    return rrd, json.loads(res.stdout)


def _ink(png: Path, text: bool) -> int:
    """Pixels of data in a screenshot's views (below the top bar, above the time panel): coloured
    ones (plots, 2-D views), or dark ones (text)."""
    import numpy as np
    from PIL import Image

    a = np.asarray(Image.open(png).convert("RGB"), dtype=int)[80:-60, 8:-8]
    if text:
        return int(np.count_nonzero(a.mean(axis=2) < 110))
    return int(np.count_nonzero(a.max(axis=2) - a.min(axis=2) > 60))


def _data_timelines(view: dict[str, Any], contents: dict[str, Any]) -> set[str]:
    """The timelines the entities a view shows are on."""
    queries = [q.lstrip("+ ").rstrip("/*") for q in view["contents"] if not q.startswith("-") and "$origin" not in q]
    out: set[str] = set()
    for e in contents["entities"]:
        if any(e["path"] == q or e["path"].startswith(q + "/") for q in queries):
            out |= set(e["timelines"])
    return out


def _alone(bp: dict[str, Any], root: str, view_id: str) -> dict[str, Any]:
    """``bp`` with the view ``view_id`` alone in the root container, the other views and
    containers cleared (the viewer refuses a blueprint with unreachable parts)."""
    out = copy.deepcopy(bp)
    keep = {f"/container/{root}", f"/view/{view_id}"}
    for key in list(out):
        top = "/".join(key.split("/")[:3])
        if key.split("/")[1] not in ("view", "container") or top in keep:
            continue
        if key == top:
            out[key] = {"Clear": {"is_recursive": True}}
        else:
            del out[key]
    container = out[f"/container/{root}"]["ContainerBlueprint"]
    container["contents"] = [f"view/{view_id}"]
    container.pop("col_shares", None)
    container.pop("row_shares", None)
    container.pop("active_tab", None)
    return out


def check(viewer: Viewer, name: str, contents: dict[str, Any], out: Path) -> dict[str, Any]:
    """Screenshot ``name``'s default layout at the end of its timeline, then each view alone."""
    page = viewer.page
    viewer.run_command("recording.seek_to_end_and_follow")
    time.sleep(SETTLE_S)
    layout = out / f"{name}.png"
    page.screenshot(path=str(layout))
    original = viewer.blueprint()
    root = original["/viewport"]["ViewportBlueprint"]["root_container"]
    opening = original["/time_panel"]["TimePanelBlueprint"].get("timeline")
    views = []
    for k, view in enumerate(contents["blueprint"]["views"]):
        bp = _alone(original, root, view["id"])
        timelines = _data_timelines(view, contents)
        timeline = opening if (not timelines or opening in timelines) else sorted(timelines)[0]
        bp["/time_panel"]["TimePanelBlueprint"]["timeline"] = timeline
        viewer.set_blueprint(bp)
        viewer.run_command("recording.seek_to_end_and_follow")
        time.sleep(SETTLE_S)
        shot = out / f"{name}_{k:02d}_{view['name'].replace(' ', '_').replace('/', '_')}.png"
        page.screenshot(path=str(shot))
        text = view["class"] == "TextDocument"
        ink = _ink(shot, text)
        views.append({"view": view["name"], "class": view["class"], "timeline": timeline, "screenshot": str(shot),
                      "ink_px": ink, "empty": ink < (MIN_TEXT_PX if text else MIN_COLOUR_PX)})
    viewer.set_blueprint(original)
    return {"layout": str(layout), "views": views, "viewer_warnings": viewer.warnings()}


def open_recording(context: Any, viewer_port: int, file_port: int, rrd: Path) -> Viewer:
    """A new page of the web viewer on the served ``rrd``, once the viewer has loaded it."""
    inner = f"http://127.0.0.1:{file_port}/{rrd.name}"
    page = context.new_page()
    page.goto(f"http://127.0.0.1:{viewer_port}/?url={urllib.parse.quote(inner, safe='')}&persist=0")
    page.wait_for_function("window._handle !== undefined", timeout=LOAD_TIMEOUT_S * 1e3)
    viewer = Viewer(page)
    t0 = time.monotonic()
    while not viewer.loaded():
        if time.monotonic() - t0 > LOAD_TIMEOUT_S:
            raise RuntimeError(f"the viewer did not load {rrd.name} in {LOAD_TIMEOUT_S:g} s")
        time.sleep(0.5)
    return viewer


# ---------------------------------------------------------------- the docs' pictures


def _small_png(images: list[Path], target: Path, columns: int, width: int, crop: bool = False) -> None:
    """A grid of ``images`` (``crop``: less the viewer's top bar and time panel) scaled to
    ``width`` pixels in all, as a palette PNG (small)."""
    from PIL import Image

    ims = [Image.open(p).convert("RGB") for p in images]
    if crop:
        ims = [im.crop((0, 36, im.width, im.height - 36)) for im in ims]
    cell_w = width // columns
    cells = [im.resize((cell_w, round(im.height * cell_w / im.width)), Image.LANCZOS) for im in ims]
    rows = -(-len(cells) // columns)
    cell_h = max(c.height for c in cells)
    sheet = Image.new("RGB", (cell_w * columns, cell_h * rows), "white")
    for i, c in enumerate(cells):
        sheet.paste(c, ((i % columns) * cell_w, (i // columns) * cell_h))
    target.parent.mkdir(parents=True, exist_ok=True)
    sheet.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(target, optimize=True)


def write_docs_pictures(results: dict[str, Any], docs: Path) -> list[str]:
    """docs/img: every plot of ``discover`` (and its layout), ``solve``'s layout, a grasp."""
    written = []
    if "discover" in results:
        r = results["discover"]
        plots = [Path(v["screenshot"]) for v in r["views"] if v["class"] == "TimeSeries"]
        _small_png(plots, docs / "discover_plots.png", 2, 1200, crop=True)
        _small_png([Path(r["layout"])], docs / "discover.png", 1, 1100)
        written += [str(docs / "discover_plots.png"), str(docs / "discover.png")]
    for name in ("solve", "grasp", "grasp_table"):
        if name in results:
            _small_png([Path(results[name]["layout"])], docs / f"{name}.png", 1, 1100)
            written.append(str(docs / f"{name}.png"))
    return written


# ---------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=None, help="folder for the recordings and screenshots (default: a temporary one)")
    p.add_argument("--docs", default=None, metavar="DIR", help="also write the small PNGs of docs/recordings.md here")
    p.add_argument("--commands", default=",".join(COMMANDS), help=f"which (default all: {','.join(COMMANDS)})")
    p.add_argument("--chromium", default="/usr/bin/chromium", help="the browser (default /usr/bin/chromium)")
    p.add_argument("--scheme", choices=("light", "dark"), default="light", help="the browser's colour scheme")
    args = p.parse_args(argv)
    names = [n.strip() for n in args.commands.split(",") if n.strip()]
    unknown = [n for n in names if n not in COMMANDS]
    if unknown:
        p.error(f"unknown command {', '.join(unknown)} (known: {', '.join(COMMANDS)})")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        p.error("needs Playwright: pip install -e '.[browser]'")
    if not Path(args.chromium).is_file():
        p.error(f"no browser at {args.chromium} (apt-get install chromium)")
    import rerun as rr

    with contextlib.ExitStack() as stack:
        out = Path(args.out) if args.out else Path(stack.enter_context(tempfile.TemporaryDirectory()))
        out.mkdir(parents=True, exist_ok=True)
        recordings = {}
        for name in names:
            print(f"recording {name}", file=sys.stderr)
            recordings[name] = write_recording(name, out)
        viewer_port = _free_port()
        rr.serve_web_viewer(web_port=viewer_port, open_browser=False)
        file_port = stack.enter_context(_file_server(out))
        results: dict[str, Any] = {}
        failures: list[str] = []
        with sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
            context = pw.chromium.launch_persistent_context(
                profile, executable_path=args.chromium, headless=True, args=CHROMIUM_ARGS, viewport=VIEWPORT,
                color_scheme=args.scheme)
            # nothing leaves the machine: the viewer's requests for examples and the like are refused
            context.route("**/*", lambda route: route.continue_() if urllib.parse.urlparse(route.request.url).hostname
                          in ("127.0.0.1", "localhost") else route.abort())
            for name, (rrd, contents) in recordings.items():
                print(f"viewing {name}", file=sys.stderr)
                try:
                    viewer = open_recording(context, viewer_port, file_port, rrd)
                    results[name] = check(viewer, name, contents, out)
                    viewer.page.close()
                except Exception as exc:  # noqa: BLE001 - reported, and the check fails
                    failures.append(f"{name}: {exc}")
                    continue
                failures += [f"{name}: view {v['view']!r} is empty" for v in results[name]["views"] if v["empty"]]
            context.close()
        docs = write_docs_pictures(results, Path(args.docs)) if args.docs else []
        print(json.dumps({"out": str(out), "results": results, "docs": docs, "failures": failures}, indent=1))
        return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
