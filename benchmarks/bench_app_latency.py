"""hipapp latency against a running server, measured in Debian's chromium.

Starts ``python -m hipapp.app`` on a free localhost port (or uses --url),
then times, in a real browser:

* first page load: navigation until the tabs are on screen (target < 5 s);
* demo ready: until every step is computed (after the first paint);
* head-circle drag -> updated FRIs on the page (contour tab; target median
  <= 0.4 s, max <= 0.6 s on 2 cores), over several drags, each to a new
  position (segmentation and FE really re-run);
* head-circle drag -> the stress preview beside the contour shows the new
  result (issue 25: median and max <= 0.5 s): the time the preview's image
  data in the page first differ from those shown before the drag (its
  ColumnDataSource's ``change`` signal, checked against a checksum of the
  image taken at the drag), and the next animation frame after it (drawn);
* from the server's log (``HIPAPP_TIMING``): per drag, the recomputation
  (segmentation + FE) and drag event -> preview data set on the server;
* in this process, on the same FE results: the preview's server work per
  new result (up to its serialised websocket message) as it was (a
  HoloViews re-draw) and as it is (a data update), their ratio and the
  message sizes (``--paths``).

Prints the median and max of each, measured in this run, beside its target, and the load average.

Usage: ``.venv/bin/python benchmarks/bench_app_latency.py [--drags 10] [--url URL]``
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "ui"))

from conftest import CHROMIUM, AppServer  # noqa: E402
from test_hipapp_browser import _TO_SCREEN, fri_values, tab  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drags", type=int, default=10)
    ap.add_argument("--url", default=None, help="an already running hipapp (default: start one)")
    ap.add_argument(
        "--paths",
        type=int,
        default=10,
        help="FE results for the in-process comparison of the preview's server work, before and now (0: none)",
    )
    args = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    server = None
    if args.url is None:
        server = AppServer(Path(tempfile.mkdtemp(prefix="bench-hipapp-")))
        url = server.url
    else:
        url = args.url
    rows = []
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(
                executable_path=CHROMIUM,
                headless=True,
                args=["--no-sandbox", "--disable-background-networking", "--disable-gpu"],
            )
            for attempt in ("first session", "second session"):
                pg = b.new_page(viewport={"width": 1400, "height": 1000})
                t0 = time.perf_counter()
                pg.goto(url)
                pg.wait_for_selector(".bk-tab >> text=6 Report", timeout=60_000)
                t_load = time.perf_counter() - t0
                pg.wait_for_selector(".hipapp-step-report >> text=✓", timeout=90_000)
                t_ready = time.perf_counter() - t0
                rows.append((f"page load ({attempt})", [t_load], "< 5 s"))
                rows.append((f"demo computed ({attempt})", [t_ready], "-"))
                if attempt == "first session":
                    pg.close()
            tab(pg, "2 Contour")
            pg.wait_for_selector(".hipapp-contour-fri >> text=neck")
            fri_t, heat_t, drawn_t = [], [], []
            missed = 0
            for k in range(args.drags):
                hx, hy = (float(pg.locator(f"{c} input").first.input_value()) for c in (".hipapp-hx", ".hipapp-hy"))
                # the handle drawn where the numbers say (its update follows the preview's): a drag starts on it
                pg.wait_for_function(_HANDLE_AT, arg=[hx, hy], timeout=30_000)
                fri0 = fri_values(pg, ".hipapp-contour-fri")
                sx, sy, _ = pg.evaluate(_TO_SCREEN, ["hip-contour", hx, hy])
                pg.evaluate(_WATCH_PREVIEW)
                # a new head-circle position every time (never a cached step): +6, -7, +8, ... screen px
                d = (6 + k) * (1 if k % 2 == 0 else -1)
                pg.mouse.move(sx, sy)
                pg.mouse.down()
                pg.mouse.move(sx + d / 2, sy + d / 2)
                pg.mouse.move(sx + d, sy + d)
                t0 = time.perf_counter()
                t0_js = pg.evaluate("() => performance.now()")
                pg.mouse.up()
                while fri_values(pg, ".hipapp-contour-fri") == fri0 and time.perf_counter() - t0 < 30:
                    time.sleep(0.01)
                if fri_values(pg, ".hipapp-contour-fri") == fri0:
                    missed += 1  # the app never saw this drag (the mouse missed the handle): not a latency
                    pg.evaluate("() => window.__preview_stop()")
                    continue
                fri_t.append(time.perf_counter() - t0)
                pg.wait_for_function("() => window.__preview_drawn !== null", timeout=30_000)
                changed, drawn = pg.evaluate("() => [window.__preview_changed, window.__preview_drawn]")
                heat_t.append((changed - t0_js) / 1e3)
                drawn_t.append((drawn - t0_js) / 1e3)
                time.sleep(0.3)
            if missed:
                print(f"{missed} of {args.drags} drags were not taken by the app (none of their times is counted)")
            rows.append(("drag -> FRIs updated", fri_t, "median <= 0.4 s, max <= 0.6 s"))
            rows.append(("drag -> stress preview data in page", heat_t, "median and max <= 0.5 s"))
            rows.append(("drag -> stress preview drawn", drawn_t, "median and max <= 0.5 s"))
            b.close()
    finally:
        if server is not None:
            log = server.output()
            with open(server.log.name) as f:
                rows.extend(_server_rows(f.read(), args.drags))
            server.stop()
            if os.environ.get("BENCH_VERBOSE"):
                print("\n".join(l for l in log.splitlines() if l.startswith("hipapp timing"))[-3000:])
    if args.paths:
        load0 = os.getloadavg()[0]
        paths, sizes = _preview_paths(args.paths)
        rows.extend(paths)
    print(f"load average (1, 5, 15 min): {' '.join(f'{v:.2f}' for v in os.getloadavg())}; {os.cpu_count()} CPUs")
    print(f"{'measurement':44s} {'n':>3s} {'median s':>9s} {'max s':>7s}  target")
    for name, vals, target in rows:
        if vals:
            print(f"{name:44s} {len(vals):3d} {statistics.median(vals):9.3f} {max(vals):7.3f}  {target}")
    if args.paths:
        (_, old, _), (_, new, _) = paths
        print(
            f"preview update on the server, HoloViews re-draw / data update (same FE results, same run, load "
            f"{load0:.1f} at its start): {statistics.median(old) / statistics.median(new):.1f}x; message "
            f"{statistics.median(sizes[0]) / 1e3:.0f} kB -> {statistics.median(sizes[1]) / 1e3:.0f} kB"
        )


def _preview_paths(n: int) -> tuple[list[tuple[str, list[float], str]], tuple[list[int], list[int]]]:
    """The preview's server work per new FE result, in this process: the former HoloViews re-draw against the
    data update (:class:`hipapp.views.stress_preview.StressPreview`), timed up to its websocket message
    (serialised), on the same ``n`` FE results of ``n`` head circles of the demo.

    Both previews are in one Bokeh document with the whole App (Contour step shown), as a session has them:
    a HoloViews re-draw's cost grows with the document (Bokeh re-walks its models when new ones arrive).
    The former preview is re-built as it was: ``heatmap_overlay(..., edges=False, annotate=False)`` in a
    DynamicMap, its image sampled with a matplotlib trifinder (:func:`_former_heatmap_element`).
    """
    import asyncio

    async def run():
        import holoviews as hv
        import panel as pn
        from bokeh.document import Document
        from bokeh.protocol import Protocol

        import hipapp.views.stress as stress
        from hipapp.app import App
        from hipapp.state import AppState
        from hipapp.views.stress_preview import StressPreview

        app = App(state=AppState(include_ensemble=False), demo=False)
        app.load_demo_now()
        s = app.state
        x, y, r = s.current_head_circle()
        fes = []
        for k in range(n + 1):
            s.set_head_circle(x + 0.5 * (k + 1) * (-1) ** k, y, r)
            fes.append(s.fe_result)
        pipe = hv.streams.Pipe(data=fes[0])
        former = stress.heatmap_element
        stress.heatmap_element = _former_heatmap_element
        old = pn.pane.HoloViews(
            hv.DynamicMap(
                lambda data: stress.heatmap_overlay(data, frame_width=300, name="old", edges=False, annotate=False),
                streams=[pipe],
            ),
            linked_axes=False,
        )
        new = StressPreview(name="new")
        new.show(fes[0])
        doc = Document()
        app.tabs.active = 1
        for pane in (pn.panel(app), old, pn.pane.Bokeh(new.figure)):
            doc.add_root(pane.get_root(doc))
        events = []
        doc.on_change(events.append)
        times, sizes = ([], []), ([], [])
        try:
            for fe in fes[1:]:
                for i, update in enumerate((lambda: pipe.send(fe), lambda: new.show(fe))):
                    events.clear()
                    t0 = time.perf_counter()
                    update()
                    msg = Protocol().create("PATCH-DOC", list(events))
                    times[i].append(time.perf_counter() - t0)
                    sizes[i].append(len(msg.content) + sum(memoryview(b.data).nbytes for b in msg.buffers or []))
        finally:
            stress.heatmap_element = former
        return times, sizes

    (old, new), sizes = asyncio.run(run())
    return [
        ("server: preview, HoloViews re-draw (before)", old, "-"),
        ("server: preview, data update (now)", new, "-"),
    ], sizes


def _former_heatmap_element(fe, *, step_mm=None):
    """The preview's image as it was sampled before (a matplotlib trifinder on a float64 grid), for comparison."""
    import holoviews as hv
    import matplotlib.tri as mtri
    import numpy as np

    from hipapp.views.stress import VM, element_von_mises_pa

    mesh = fe.mesh
    nodes_mm = np.asarray(mesh.nodes_m, float) * 1e3
    tris = np.asarray(mesh.triangles, int)[:, :3]
    vm_mpa = element_von_mises_pa(fe) * 1e-6
    finder = mtri.Triangulation(nodes_mm[:, 0], nodes_mm[:, 1], tris).get_trifinder()
    step = float(step_mm or max(0.2, min(0.5, float(mesh.spacing_mm))))
    (x0, y0), (x1, y1) = nodes_mm.min(axis=0), nodes_mm.max(axis=0)
    xs, ys = np.arange(x0, x1 + step, step), np.arange(y0, y1 + step, step)
    idx = finder(*np.meshgrid(xs, ys))
    field = np.where(idx >= 0, vm_mpa[np.clip(idx, 0, None)], np.nan)
    return hv.Image((xs, ys, field), kdims=["x", "y"], vdims=[hv.Dimension(VM, label="von Mises", unit="MPa")])


#: JS: is the head-centre handle drawn at (x, y) (data px, within 0.02 px)?
_HANDLE_AT = """([x, y]) => {
  const m = Bokeh.documents.map(d => d.get_model_by_name('hip-contour')).find(v => v);
  const r = m && m.renderers.find(r => r.data_source && r.data_source.data.role);
  if (!r) return false;
  const d = r.data_source.data;
  return Math.abs(d.x[0] - x) < 0.02 && Math.abs(d.y[0] - y) < 0.02;
}"""

#: JS: watch the contour step's stress preview; record when its image data first differ from those shown now
#: (a new array with another checksum; seen by the source's change signal or a 2 ms poll), and the next
#: animation frame after that (the browser has drawn it).
_WATCH_PREVIEW = """() => {
  const m = Bokeh.documents.map(d => d.get_model_by_name('contour-heatmap')).find(x => x);
  const src = m.renderers.find(r => r.data_source && r.data_source.data.image).data_source;
  const sig = (a) => { let s = 0, n = 0;
    for (let i = 0; i < a.length; i++) { if (a[i] === a[i]) { s += a[i]; n++; } } return `${a.length}:${n}:${s}`; };
  const shown = src.data.image[0], before = sig(shown);
  window.__preview_changed = null; window.__preview_drawn = null;
  if (window.__preview_stop) window.__preview_stop();
  const check = () => {
    const now = src.data.image[0];  // a new result is a new array (identity first: cheap every 2 ms)
    if (window.__preview_changed !== null || now === shown || sig(now) === before) return;
    window.__preview_changed = performance.now();
    window.__preview_stop();
    requestAnimationFrame(() => { window.__preview_drawn = performance.now(); });
  };
  src.change.connect(check);
  const timer = setInterval(check, 2);
  window.__preview_stop = () => { clearInterval(timer); src.change.disconnect(check); };
}"""


def _server_rows(log: str, drags: int) -> list[tuple[str, list[float], str]]:
    """Per-drag server times from the log (``HIPAPP_TIMING``): recomputation, drag event -> preview data set.

    Only the last ``drags`` drags (the page's own loading comes before them).
    """
    applied = [float(v) for v in re.findall(r"drag applied in ([0-9.]+) s", log)][-drags:]
    events = [float(v) for v in re.findall(r"drag event \([^)]*\) at ([0-9.]+)", log)]
    sent = [float(v) for v in re.findall(r"stress preview data set in [0-9.]+ s at ([0-9.]+)", log)]
    to_preview = []
    for t in sent:
        before = [e for e in events if e <= t]
        if before:
            to_preview.append(t - before[-1])
    return [
        ("server: drag applied (segment + FE)", applied, "-"),
        ("server: drag event -> preview data set", to_preview[-drags:], "-"),
    ]


if __name__ == "__main__":
    main()
