"""Report figures as PNG bytes: hip overlay (C), von Mises heatmap (D), force history, FRI bars.

Privacy: a DXA export may carry the patient's name or ID burned into its
pixels (often in a corner, in white or in colour).  The hip overlay is
therefore cropped to the femur's bounding box plus
:data:`REPORT_CROP_MARGIN_MM` (:func:`report_crop_box`), so that nothing
outside the bone and its surroundings reaches a report, and a colour
export's overlay pixels are drawn as the inpainted scan around them (the
loader filled them, :mod:`hipfrac_core.imaging.overlay`), never as the
annotation.  Text burned in over the femur itself in white or black cannot
be told from bone and would remain (a limitation of reading exports).

The overlay comes from the segmentation's own renderer
(:func:`hipfrac_core.femur.overlay.render_overlay`, OpenCV, at the image's
pixels) and the heat map from :mod:`hipfrac_core.report.stress_map` (a
direct rasteriser, at the size the PDF shows it); they need the live
objects of an assessment and return None for one reloaded from JSON.  The
force history, FRI, ensemble and trend plots are drawn from the JSON record
alone: the force history and the FRI bars drawn directly
(:mod:`hipfrac_core.report.charts`), the ensemble and trend figures with
matplotlib's Agg canvas used directly (no pyplot, one draw each); all at
the resolution printed (:data:`PRINT_DPI`).  :func:`all_figures` renders
each once; the PDF and the HTML embed the same PNG bytes, and the same
assessment gives the same bytes every run.
"""
from __future__ import annotations

import datetime as dt
import io

import numpy as np

from hipfrac_core.report.fall_conditions import single_fall_label, standard_of

__all__ = ["PRINT_DPI", "SHOWN_WIDTH_MM", "overlay_png", "heatmap_png", "force_history_png", "fri_bars_png", "ensemble_png", "trend_png",
           "all_figures", "live_figures", "LIVE_FIGURES",
           "CASE_LABELS", "ENSEMBLE_CASE_LABELS", "ENSEMBLE_CASE_COLOURS",
           "report_crop_box", "pad_to_aspect", "REPORT_CROP_MARGIN_MM", "PAD_RGB"]

#: Margin (mm) kept round the femur's bounding box in a report image: room for the head circle,
#: the axes and the load surfaces, not for the corners where exports print names and IDs.
REPORT_CROP_MARGIN_MM = 10.0

CASE_LABELS = {
    "subject_specific": "Subject-specific",
    "fixed_head": "Femoral head fixed (model's impact force, Fig. 6.12)",
    "kroonenberg": "Non-subject-specific 1 (Kroonenberg)",
    "yoshikawa": "Non-subject-specific 2 (Yoshikawa)",
    "regression": "Regression Eq. 6.3/6.4",
}
#: Load cases of the ensemble, in clinicians' words.
ENSEMBLE_CASE_LABELS = {"subject_specific": "Subject-specific (impact and joint force)",
                        "fixed_head": "Femoral head held fixed (same impact force)"}
ROI_LABELS = {"neck": "Femoral neck", "intertrochanter": "Intertrochanter", "subtrochanter": "Subtrochanter",
              "whole": "Whole proximal femur"}


#: Print resolution (px per inch at the size shown) of the figures; the heat map's is its own, the same.
PRINT_DPI = 150
#: Width (mm) each figure is shown at in the PDF (A4 less 28 mm margins; see :mod:`hipfrac_core.report.pdf`).
SHOWN_WIDTH_MM = {"heatmap": 87.0, "force_history": 92.0, "fri_bars": 86.0, "ensemble": 120.0, "trend": 110.0}


def _figure(name: str, figsize: tuple[float, float], margins: dict[str, float]):
    """A matplotlib Figure on an Agg canvas (no pyplot), laid out by fixed ``margins`` (figure fractions).

    Drawn at the resolution it is printed at: ``figsize`` (inches, the
    figure's design size, which fixes how large its fonts look) scaled to its
    shown width (:data:`SHOWN_WIDTH_MM`) at :data:`PRINT_DPI`.  Fixed
    margins instead of ``bbox_inches="tight"``, which draws every figure
    twice.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    dpi = PRINT_DPI * SHOWN_WIDTH_MM[name] / 25.4 / figsize[0]
    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(**margins)
    return fig


def _png(fig) -> bytes:
    """The figure as PNG bytes; no metadata, so the same figure gives the same bytes."""
    buf = io.BytesIO()
    fig.canvas.print_png(buf, metadata={"Software": None})
    return buf.getvalue()


def report_crop_box(geometry, shape, spacing_mm: float) -> tuple[int, int, int, int] | None:
    """Rows and columns ``(r0, r1, c0, c1)`` (half-open) of the femur plus the margin, or None.

    The femur is the segmentation's mask, else its contour, else its head
    circle (a failed segmentation keeps what it found); with none of them
    there is no region known to be free of burned-in text, and None says so.
    """
    rows, cols = shape
    pts = None
    if geometry.mask is not None and np.asarray(geometry.mask).any():
        yy, xx = np.nonzero(np.asarray(geometry.mask))
        pts = np.column_stack([xx, yy]).astype(float)
    elif geometry.contour_px is not None and len(geometry.contour_px):
        pts = np.asarray(geometry.contour_px, float)
    if geometry.head_center_px is not None and geometry.head_radius_px is not None:
        (cx, cy), r = geometry.head_center_px, geometry.head_radius_px
        disc = np.array([[cx - r, cy - r], [cx + r, cy + r]], float)
        pts = disc if pts is None else np.vstack([pts, disc])
    if pts is None:
        return None
    m = REPORT_CROP_MARGIN_MM / spacing_mm
    c0, r0 = np.floor(pts.min(axis=0) - m).astype(int)
    c1, r1 = np.ceil(pts.max(axis=0) + m).astype(int) + 1
    r0, c0 = max(int(r0), 0), max(int(c0), 0)
    r1, c1 = min(int(r1), rows), min(int(c1), cols)
    return (r0, r1, c0, c1) if r1 > r0 and c1 > c0 else None


def overlay_png(assessment) -> bytes | None:
    """Hip image with contour, head circle, axes and ROIs (C's render_overlay), cropped to the femur; or None.

    The crop is padded (neutral black) back to the image's proportions.

    None also when nothing of the femur was found: the uncropped image may
    show burned-in identifiers (see the module docstring).
    """
    if assessment.hip_image is None or assessment.geometry is None:
        return None
    from PIL import Image

    from hipfrac_core.femur.overlay import render_overlay

    img, geo = assessment.hip_image, assessment.geometry
    box = report_crop_box(geo, img.shape, img.spacing_mm)
    if box is None:
        return None
    r0, r1, c0, c1 = box
    rgb = np.asarray(render_overlay(img, geo), dtype=np.uint8)[r0:r1, c0:c1]
    rgb, _ = pad_to_aspect(rgb, img.shape[0] / img.shape[1])
    from hipfrac_core.report.raster import PNG_COMPRESS_LEVEL

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb)).save(buf, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
    return buf.getvalue()


#: RGB of the padding round a cropped report image (neutral black, the windowed background's colour).
PAD_RGB = (0, 0, 0)


def pad_to_aspect(rgb: np.ndarray, aspect: float) -> tuple[np.ndarray, tuple[int, int]]:
    """Pad ``rgb`` (rows, cols, 3) with :data:`PAD_RGB` to ``rows / cols == aspect`` (centred).

    A crop keeps the uncropped image's proportions, so the report layouts
    made for it (figure height = width x aspect) are unchanged.  Returns the
    padded image and the (row, column) offset of ``rgb`` in it.
    """
    rows, cols = rgb.shape[:2]
    want_rows = max(rows, int(round(cols * aspect)))
    want_cols = max(cols, int(round(want_rows / aspect)))
    out = np.empty((want_rows, want_cols, 3), np.uint8)
    out[...] = PAD_RGB
    dy, dx = (want_rows - rows) // 2, (want_cols - cols) // 2
    out[dy:dy + rows, dx:dx + cols] = rgb
    return out, (dy, dx)


def heatmap_png(assessment, case: str = "subject_specific") -> bytes | None:
    """Von Mises stress map (MPa colour bar) of one FE case, drawn at the size shown (:mod:`.stress_map`), or None."""
    fe = (assessment.fe or {}).get(case)
    if fe is None:
        return None
    from hipfrac_core.report.stress_map import render_stress_map

    return render_stress_map(fe, width_mm=SHOWN_WIDTH_MM["heatmap"], case_words=CASE_LABELS.get(case)).png()


def force_history_png(record: dict) -> bytes | None:
    """Impact force on the trochanter and joint force on the head (kN) vs time after impact (ms)."""
    fh = record.get("force_history")
    if not fh or not fh.get("t_s"):
        return None
    from hipfrac_core.report.charts import line_chart_png

    bl = record.get("body_level") or {}
    peak = []
    if bl.get("time_to_peak_s") is not None and bl.get("peak_impact_force_N") is not None:
        peak = [(1e3 * bl["time_to_peak_s"], 1e-3 * bl["peak_impact_force_N"], "tab:red")]
    w = SHOWN_WIDTH_MM["force_history"]
    return line_chart_png(1e3 * np.asarray(fh["t_s"], float),
                          [{"y": 1e-3 * np.asarray(fh["impact_force_N"], float), "colour": "tab:red",
                            "label": "impact force (trochanter)"},
                           {"y": 1e-3 * np.asarray(fh["joint_force_N"], float), "colour": "tab:blue", "dashed": True,
                            "label": "joint force (femoral head)"}],
                          xlabel="time after impact (ms)", ylabel="force (kN)", width_mm=w, height_mm=w * 2.4 / 5.2,
                          markers=peak)


def fri_bars_png(record: dict) -> bytes | None:
    """FRI per ROI and load case (layout of thesis Fig. 6.7) with the FRI = 1 line."""
    fe = record.get("fe") or {}
    if not fe:
        return None
    from hipfrac_core.report.charts import bar_chart_png

    cases = [c for c in CASE_LABELS if c in fe]
    series = [(CASE_LABELS[c], [np.nan if fe[c]["fri"].get(r) is None else float(fe[c]["fri"][r])
                                for r in ROI_LABELS]) for c in cases]
    w = SHOWN_WIDTH_MM["fri_bars"]
    return bar_chart_png([v.replace(" proximal femur", "") for v in ROI_LABELS.values()], series, ylabel="FRI (-)",
                         width_mm=w, height_mm=w * 2.4 / 5.2, hline=1.0)


#: Colours of the ensemble's load cases (subject-specific, head fixed).
ENSEMBLE_CASE_COLOURS = {"subject_specific": "tab:red", "fixed_head": "tab:blue"}


def ensemble_png(record: dict) -> bytes | None:
    """FRI over the fall ensemble per ROI and load case (box = 25-75 %, whiskers = 5-95 %), single fall marked.

    Drawn from the record's ``ensemble.load_cases`` quantiles alone (no
    member arrays are stored); None without an ensemble.
    """

    e = record.get("ensemble") or {}
    lc = e.get("load_cases") or {}
    cases = [c for c in ENSEMBLE_CASE_LABELS if c in lc]
    if not cases:
        return None
    from matplotlib.artist import Artist
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    fig = _figure("ensemble", (6.4, 2.9), {"left": 0.08, "right": 0.98, "bottom": 0.09, "top": 0.91})
    ax = fig.add_subplot()
    w = 0.8 / len(cases)
    handles: list[Artist] = []
    for i, c in enumerate(cases):
        col = ENSEMBLE_CASE_COLOURS.get(c, "tab:gray")
        stats, pos, single = [], [], []
        for j, roi in enumerate(ROI_LABELS):
            s = lc[c].get(roi) or {}
            q = {k: (np.nan if v is None else float(v)) for k, v in (s.get("fri_quantiles") or {}).items()}
            if not q or not np.all(np.isfinite([q.get(k, np.nan) for k in ("5", "25", "50", "75", "95")])):
                continue
            stats.append({"whislo": q["5"], "q1": q["25"], "med": q["50"], "q3": q["75"], "whishi": q["95"],
                          "fliers": []})
            x = j + (i - (len(cases) - 1) / 2) * w
            pos.append(x)
            single.append((x, s.get("single_fall_fri")))
        if not stats:
            continue
        ax.bxp(stats, positions=pos, widths=w * 0.8, showfliers=False, patch_artist=True,
               boxprops={"facecolor": col, "alpha": 0.35, "edgecolor": col},
               medianprops={"color": col, "lw": 1.6}, whiskerprops={"color": col}, capprops={"color": col})
        pts = [(x, v) for x, v in single if v is not None]
        if pts:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "D", color="k", mfc=col, ms=5, zorder=5)
        handles.append(Patch(facecolor=col, alpha=0.35, edgecolor=col, label=ENSEMBLE_CASE_LABELS[c]))
    handles.append(Line2D([], [], marker="D", ls="", color="k", mfc="w", label=single_fall_label(standard_of(record))))
    ax.axhline(1.0, color="k", lw=0.8, ls=":")
    ax.set_xticks(range(len(ROI_LABELS)), [v.replace(" proximal femur", "") for v in ROI_LABELS.values()],
                  fontsize=8)
    ax.set_xlim(-0.6, len(ROI_LABELS) - 0.4)
    ax.set_ylabel("FRI (-)")
    ax.set_title(f"{e.get('n', '?')} simulated falls", fontsize=9)
    ax.legend(handles=handles, fontsize=6.5, loc="upper right")
    ax.grid(alpha=0.3, axis="y")
    return _png(fig)


def trend_png(record: dict) -> bytes | None:
    """Neck aBMD (g/cm^2, left axis) and neck FRI (-, right axis) against visit date; None without a trend.

    Drawn from the record's ``trend.visits`` alone.  The x axis is the visit
    date when every visit has one, else the visit number (a scan without a
    date cannot be placed in time).
    """
    visits = (record.get("trend") or {}).get("visits") or []
    if len(visits) < 2:
        return None
    dates = [v.get("visit_date") for v in visits]
    x: list[dt.date] | list[int]
    if all(dates):
        x = [dt.date.fromisoformat(d[:10]) for d in dates]
        xlabel = "visit date"
    else:
        x = list(range(1, len(visits) + 1))
        xlabel = "visit number (not every scan has a date)"

    def col(key):
        return np.array([np.nan if v.get(key) is None else float(v[key]) for v in visits], float)

    abmd, fri = col("neck_abmd_g_cm2"), col("neck_fri")
    cur = np.array([bool(v.get("current")) for v in visits])
    fig = _figure("trend", (5.2, 2.3), {"left": 0.12, "right": 0.88, "bottom": 0.3, "top": 0.96})
    ax = fig.add_subplot()
    ax.plot(x, abmd, "-", color="tab:blue", lw=1)
    for i, xi in enumerate(x):
        ax.plot([xi], [abmd[i]], "o", color="tab:blue", mfc="tab:blue" if cur[i] else "white", ms=5)
    ax.set_ylabel("neck aBMD (g/cm$^2$)", color="tab:blue")
    ax.set_xlabel(xlabel)
    ax2 = ax.twinx()
    ax2.plot(x, fri, "-", color="tab:red", lw=1)
    for i, xi in enumerate(x):
        ax2.plot([xi], [fri[i]], "s", color="tab:red", mfc="tab:red" if cur[i] else "white", ms=5)
    ax2.axhline(1.0, color="tab:red", lw=0.8, ls=":")
    ax2.set_ylabel("neck FRI (-)", color="tab:red")
    finite = fri[np.isfinite(fri)]
    ax2.set_ylim(0, max(1.1, 1.15 * float(finite.max())) if finite.size else 1.1)
    if not all(dates):
        ax.set_xticks(x)
    fig.autofmt_xdate(rotation=30, bottom=0.3)
    ax.grid(alpha=0.3)
    return _png(fig)


#: The figures drawn from an assessment's live objects (image, segmentation, FE fields); the rest need only its record.
LIVE_FIGURES = ("overlay", "heatmap")


def live_figures(assessment) -> dict[str, bytes | None]:
    """The figures of :data:`LIVE_FIGURES` by name (for :func:`all_figures`'s ``drawn``)."""
    return {"overlay": overlay_png(assessment), "heatmap": heatmap_png(assessment)}


def all_figures(assessment, record: dict, *, drawn=None) -> dict[str, bytes | None]:
    """Every report figure by name (None where unavailable).

    ``drawn``: figures drawn already, by name (e.g. :func:`live_figures` in
    the process that computed the assessment, while another renders the
    report), used as they are: the same bytes as drawn here.
    """
    done = dict(drawn or {})

    def fig(name: str, draw):
        return done[name] if name in done else draw()

    return {"overlay": fig("overlay", lambda: overlay_png(assessment)),
            "heatmap": fig("heatmap", lambda: heatmap_png(assessment)),
            "force_history": fig("force_history", lambda: force_history_png(record)),
            "fri_bars": fig("fri_bars", lambda: fri_bars_png(record)),
            "ensemble": fig("ensemble", lambda: ensemble_png(record)), "trend": fig("trend", lambda: trend_png(record))}
