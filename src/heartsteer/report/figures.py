"""Figures of the patient and study reports, as PNG bytes (matplotlib, no pyplot state).

Each function returns a :class:`Picture` (PNG bytes, size, alt text) or None when there
is nothing to draw. Colours: LV endocardium red, LV epicardium green, RV endocardium
blue; image contours white, the pilot dashed, the controlled run solid.

Size (issue #19): a picture is stored as small as looks the same. Plots (lines, text,
flat colours) become palette PNGs of at most 256 colours, exact for flat colours and
within a shade on anti-aliased edges; pictures with photographic content (the MRI
images under the contour overlays, rendered 3D surfaces, segmentation montages) become
WebP at quality :data:`PHOTO_QUALITY`, which every current browser shows. Each is kept
only when it is smaller than the PNG it replaces (:func:`compact`).
"""

from __future__ import annotations

import base64
import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["Picture", "TYPE_COLOURS", "contour_overlays", "distance_per_slice", "error_effort",
           "compact", "encode_photo", "node_paths", "picture_from_png", "study_bars"]

TYPE_COLOURS = {"lv_endo": "#e8413c", "lv_epi": "#37b24d", "rv_endo": "#1c7ed6", "rv_epi": "#ae3ec9"}
TYPE_NAMES = {"lv_endo": "LV endocardium", "lv_epi": "LV epicardium", "rv_endo": "RV endocardium",
              "rv_epi": "RV epicardium"}
#: WebP quality of photographic pictures: at 80 the contour lines stay sharp and a
#: segmentation montage takes a small part of its PNG.
PHOTO_QUALITY = 80
#: WebP quality of the page's copies of the segmentation montages: a page may hold a dozen,
#: each a grid of every frame; their full-size PNGs stay in segment/overlays/.
MONTAGE_QUALITY = 70
#: Palette size of plots.
PLOT_COLOURS = 256

RUN_STYLES = {"pilot": {"linestyle": (0, (4, 2)), "linewidth": 1.3},
              "controlled": {"linestyle": "-", "linewidth": 1.5},
              "adapted mesh": {"linestyle": "-", "linewidth": 1.5}}


@dataclass(frozen=True)
class Picture:
    """A picture for the page: its encoded bytes (``png``: PNG, or WebP when ``mime`` is
    ``image/webp``), size in pixels and alt text."""

    png: bytes
    width: int
    height: int
    alt: str
    mime: str = "image/png"

    @property
    def base64(self) -> str:
        return base64.b64encode(self.png).decode("ascii")


def picture_from_png(png: bytes, alt: str) -> Picture:
    """Wrap PNG bytes (reads the size from the header)."""
    if png[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{alt}: not PNG data")
    width = int.from_bytes(png[16:20], "big")
    height = int.from_bytes(png[20:24], "big")
    return Picture(png, width, height, alt)


def _figure(width_in: float, height_in: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(width_in, height_in), dpi=100, layout="constrained")


def encode_photo(bgr: NDArray[np.uint8], alt: str, quality: int = PHOTO_QUALITY) -> Picture:
    """A BGR (or grey) uint8 image as a WebP :class:`Picture` (quality 1-100)."""
    import cv2

    img = np.ascontiguousarray(bgr, np.uint8)
    ok, buf = cv2.imencode(".webp", img, [cv2.IMWRITE_WEBP_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - cv2 encodes any uint8 image
        raise OSError(f"{alt}: cannot encode as WebP")
    return Picture(buf.tobytes(), int(img.shape[1]), int(img.shape[0]), alt, "image/webp")


def _palette_png(png: bytes) -> bytes:
    from PIL import Image

    with Image.open(io.BytesIO(png)) as im:
        rgb = im.convert("RGB")
    q = rgb.quantize(PLOT_COLOURS, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
    out = io.BytesIO()
    q.save(out, format="PNG", optimize=True)
    return out.getvalue()


def compact(pic: Picture, *, photo: bool = False) -> Picture:
    """``pic`` re-encoded smaller: WebP when ``photo``, else a palette PNG; ``pic`` itself
    when that is not smaller (or it is not a PNG)."""
    if pic.mime != "image/png":
        return pic
    if photo:
        import cv2

        img = cv2.imdecode(np.frombuffer(pic.png, np.uint8), cv2.IMREAD_COLOR)
        smaller = encode_photo(img, pic.alt)
    else:
        smaller = Picture(_palette_png(pic.png), pic.width, pic.height, pic.alt)
    return smaller if len(smaller.png) < len(pic.png) else pic


def _save(fig, alt: str, dpi: int = 100, *, photo: bool = False) -> Picture:
    """The figure as a :class:`Picture`, compacted (:func:`compact`); ``photo`` for figures
    that show images."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, facecolor=fig.get_facecolor())
    return compact(picture_from_png(buf.getvalue(), alt), photo=photo)


# ------------------------------------------------------------------ contour overlays


def _crop(arcs_px: Sequence[NDArray], shape: tuple[int, int], margin: float) -> tuple[float, float, float, float]:
    """(r0, r1, c0, c1) of a square crop around pixel polylines."""
    if not arcs_px:
        return 0.0, shape[0] - 1.0, 0.0, shape[1] - 1.0
    pts = np.vstack(arcs_px)
    lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
    size = float(max(hi - lo))
    mid = (lo + hi) / 2
    return mid[0] - size / 2, mid[0] + size / 2, mid[1] - size / 2, mid[1] + size / 2


def contour_overlays(
    planes: Mapping[int, object],
    image_arcs: Mapping[tuple[int, int], Mapping[str, list[NDArray]]],
    model_lines: Mapping[str, Mapping[tuple[int, int], Mapping[str, list[NDArray]]]],
    *,
    frames: Sequence[int],
    slice_ids: Sequence[int],
    title: str,
    image_kind: str = "intensity",
    margin: float = 10.0,
    tile_inches: float = 1.7,
) -> Picture | None:
    """A grid of image tiles (rows: frames, columns: slices) with contours drawn on them.

    Parameters
    ----------
    planes : mapping of slice id to ImagePlane (or anything with ``images`` (F, rows, cols)); may be empty
    image_arcs : mapping of (frame, slice id) to {type: [pixel (row, col) polylines]}
        The image (reference) contours, drawn white.
    model_lines : mapping of run name to {(frame, slice id): {type: [pixel polylines]}}
        Model contours per run ("pilot" dashed, "controlled" / "adapted mesh" solid), type-coloured.
    frames, slice_ids : which tiles.
    image_kind : "intensity" or "label" (label maps use a fixed grey scale 0 … 3).
    """
    frames, slice_ids = list(frames), list(slice_ids)
    if not frames or not slice_ids:
        return None
    rows, cols = len(frames), len(slice_ids)
    fig = _figure(tile_inches * cols + 0.2, tile_inches * rows + 0.6)
    fig.set_facecolor("#111")
    axes = np.atleast_2d(fig.subplots(rows, cols, squeeze=False))
    for j, sid in enumerate(slice_ids):
        plane = planes.get(sid)
        # one crop per slice, around every contour shown in its column
        px = [
            p
            for f in frames
            for lines in [image_arcs.get((f, sid), {})] + [m.get((f, sid), {}) for m in model_lines.values()]
            for polys in lines.values()
            for p in polys
            if len(p)
        ]
        shape = plane.images.shape[1:] if plane is not None else (256, 256)
        r0, r1, c0, c1 = _crop(px, shape, margin)
        if plane is not None:
            # only the crop and a pixel round it (for the bilinear interpolation at the
            # tile's edge) are drawn, at their place: the same picture, pixel for pixel,
            # without resampling the whole image for every tile (which slowed every report)
            ra, rb = max(int(r0) - 1, 0), min(int(r1) + 2, shape[0])
            ca, cb = max(int(c0) - 1, 0), min(int(c1) + 2, shape[1])
            block = plane.images[:, max(int(r0), 0):int(r1) + 1, max(int(c0), 0):int(c1) + 1]
            lo, hi = (
                (0.0, 3.0) if image_kind == "label" else np.percentile(block, [0.5, 99.5]) if block.size else (0, 1)
            )
        for i, f in enumerate(frames):
            ax = axes[i, j]
            ax.set_facecolor("black")
            if plane is not None and f < plane.images.shape[0]:
                if rb > ra and cb > ca:
                    ax.imshow(plane.images[f, ra:rb, ca:cb], cmap="gray", vmin=lo, vmax=hi if hi > lo else lo + 1,
                              interpolation="bilinear", origin="upper",
                              extent=(ca - 0.5, cb - 0.5, rb - 0.5, ra - 0.5))
            for polys in image_arcs.get((f, sid), {}).values():
                for p in polys:
                    ax.plot(p[:, 1], p[:, 0], color="white", linewidth=2.4, alpha=0.55, solid_capstyle="round")
            for run, lines in model_lines.items():
                style = RUN_STYLES.get(run, RUN_STYLES["controlled"])
                for typ, polys in lines.get((f, sid), {}).items():
                    for p in polys:
                        ax.plot(p[:, 1], p[:, 0], color=TYPE_COLOURS.get(typ, "yellow"), **style)
            ax.set_xlim(c0, c1)
            ax.set_ylim(r1, r0)
            ax.set_xticks([])
            ax.set_yticks([])
            for s in ax.spines.values():
                s.set_visible(False)
            ax.set_title(f"slice {sid}, frame {f}", color="#ddd", fontsize=7, pad=2)
    fig.suptitle(title, color="white", fontsize=10)
    return _save(fig, title, photo=True)


# ------------------------------------------------------------------ distances over time


def distance_per_slice(
    per_frame: Mapping[str, Mapping[str, Mapping[str, Sequence[float | None]]]],
    *,
    frame_times: Sequence[float] | None = None,
    columns: int = 4,
    title: str = "Contour distance per slice over the cycle",
) -> Picture | None:
    """One panel per slice: the contour distance (mm) of each type per frame, pilot dashed, controlled solid.

    Parameters
    ----------
    per_frame : {run: {type: {"<slice id>": [mm per frame, None where missing]}}}
        ``contour_distance_mm_per_frame`` of ``metrics.json``.
    frame_times : (F,) s, optional
        x axis in ms of simulation time; default the frame index.
    """
    slices = sorted({s for run in per_frame.values() for typ in run.values() for s in typ}, key=int)
    if not slices:
        return None
    columns = max(1, min(columns, len(slices)))
    rows = -(-len(slices) // columns)
    fig = _figure(2.8 * columns, 2.1 * rows + 0.5)
    axes = np.atleast_1d(fig.subplots(rows, columns, squeeze=False, sharey=True)).reshape(-1)
    ymax = 0.0
    for k, sid in enumerate(slices):
        ax = axes[k]
        for run in ("pilot", "controlled"):
            for typ, by_slice in per_frame.get(run, {}).items():
                values = by_slice.get(sid)
                if values is None:
                    continue
                y = np.array([np.nan if v is None else float(v) for v in values])
                x = (np.asarray(frame_times[: len(y)], float) * 1000 if frame_times is not None
                     and len(frame_times) >= len(y) else np.arange(len(y)))
                ax.plot(x, y, color=TYPE_COLOURS.get(typ, "k"), marker="o", markersize=2.5,
                        label=f"{TYPE_NAMES.get(typ, typ)}, {run}", **RUN_STYLES[run])
                if np.isfinite(y).any():
                    ymax = max(ymax, float(np.nanmax(y)))
        ax.set_title(f"slice {sid}", fontsize=9)
        ax.grid(alpha=0.3)
        ax.set_xlabel("simulation time (ms)" if frame_times is not None else "frame", fontsize=8)
        if k % columns == 0:
            ax.set_ylabel("distance (mm)", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes[len(slices):]:
        ax.set_visible(False)
    axes[0].set_ylim(0, ymax * 1.08 if ymax > 0 else 1.0)
    handles, labels = axes[0].get_legend_handles_labels()
    seen = {}
    for ax in axes[: len(slices)]:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(label, handle)
    fig.legend(list(seen.values()), list(seen.keys()), loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=11)
    return _save(fig, title)


# ------------------------------------------------------------------ node paths


def node_paths(
    paths: Sequence[Mapping],
    *,
    title: str = "Paths of control nodes in their slice planes",
) -> Picture | None:
    """Per control node: its in-plane path (top) and in-plane distance to its targets over time (bottom).

    Parameters
    ----------
    paths : sequence of mapping with keys
        ``node`` (int), ``slice`` (int), ``pilot_uv`` (T, 2) mm and ``pilot_time`` (T,) s,
        ``controlled_uv`` (S, 2) mm and ``controlled_time`` (S,) s, ``targets_uv`` (k, 2) mm,
        ``target_times`` (k,) s, ``radius`` (mm, the target set's radius r_D),
        ``pilot_distance`` (T,) and ``controlled_distance`` (S,) mm to the node's nearest-in-time target.
    """
    if not paths:
        return None
    n = len(paths)
    fig = _figure(3.0 * n, 5.6)
    axes = fig.subplots(2, n, squeeze=False, height_ratios=[1.5, 1.0])
    for k, p in enumerate(paths):
        ax = axes[0, k]
        ax.plot(*np.asarray(p["pilot_uv"]).T, color="0.45", label="pilot", **RUN_STYLES["pilot"])
        ax.plot(*np.asarray(p["controlled_uv"]).T, color="#d9480f", label="controlled", **RUN_STYLES["controlled"])
        tuv = np.asarray(p["targets_uv"]).reshape(-1, 2)
        ax.plot(*np.asarray(p["controlled_uv"])[:1].T, "o", color="k", markersize=4, label="start")
        ax.plot(tuv[:, 0], tuv[:, 1], "x", color="#1c7ed6", markersize=8, markeredgewidth=2, label="target")
        for t in tuv:
            ax.add_patch(_circle(t, float(p.get("radius", 0.5))))
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"node {p['node']} (slice {p['slice']})", fontsize=9)
        ax.set_xlabel("u (mm, along rows)", fontsize=8)
        ax.set_ylabel("v (mm, along columns)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ax = axes[1, k]
        ax.plot(
            np.asarray(p["pilot_time"]) * 1000, p["pilot_distance"], color="0.45", label="pilot", **RUN_STYLES["pilot"]
        )
        ax.plot(np.asarray(p["controlled_time"]) * 1000, p["controlled_distance"], color="#d9480f", label="controlled",
                **RUN_STYLES["controlled"])
        for t in np.asarray(p["target_times"]).reshape(-1):
            ax.axvline(t * 1000, color="#1c7ed6", linewidth=0.8, alpha=0.7)
        ax.axhline(float(p.get("radius", 0.5)), color="#1c7ed6", linestyle=":", linewidth=0.8)
        ax.set_xlabel("time (ms)", fontsize=8)
        ax.set_ylabel("in-plane distance to target (mm)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=11)
    return _save(fig, title)


def _circle(centre, radius):
    from matplotlib.patches import Circle

    return Circle(tuple(centre), radius, fill=False, edgecolor="#1c7ed6", linewidth=0.8, linestyle=":")


# ------------------------------------------------------------------ error and effort


def error_effort(
    *,
    target_time: NDArray[np.float64],
    error_controlled: NDArray[np.float64],
    error_pilot: NDArray[np.float64] | None,
    radius: float,
    force_time: NDArray[np.float64] | None,
    force_sq_sum: NDArray[np.float64] | None,
    force_max: NDArray[np.float64] | None,
    deviation_time: NDArray[np.float64] | None = None,
    deviation_max: NDArray[np.float64] | None = None,
    deviation_mean: NDArray[np.float64] | None = None,
    title: str = "Target error, control effort and deviation from the pilot over time",
) -> Picture | None:
    """Three panels over time: in-plane target error per target time (median and range, pilot and
    controlled), control effort (Σ|u|² over the nodes and max |u|), deviation from the pilot.

    Parameters
    ----------
    target_time : (k,) s; error_controlled, error_pilot : (k,) mm, one per target
    radius : r_D, mm (drawn as a line)
    force_time : (S,) s; force_sq_sum : (S,) µN²; force_max : (S,) µN
    deviation_time : (S,) s; deviation_max, deviation_mean : (S,) mm
    """
    if len(target_time) == 0 and force_time is None:
        return None
    panels = 3 if deviation_time is not None else 2
    fig = _figure(4.0 * panels, 3.4)
    axes = fig.subplots(1, panels, squeeze=False)[0]
    ax = axes[0]
    times = np.unique(np.round(np.asarray(target_time, float), 9))
    for name, err, colour, dx in (
        ("pilot", error_pilot, "0.45", -0.004),
        ("controlled", error_controlled, "#d9480f", 0.004),
    ):
        if err is None:
            continue
        err = np.asarray(err, float)
        med = np.array([np.median(err[np.isclose(target_time, t)]) for t in times])
        lo = np.array([err[np.isclose(target_time, t)].min() for t in times])
        hi = np.array([err[np.isclose(target_time, t)].max() for t in times])
        x = (times + dx) * 1000
        ax.errorbar(x, med, yerr=[med - lo, hi - med], fmt="o", color=colour, capsize=3, markersize=4,
                    label=f"{name} (median, min–max)")
    ax.axhline(radius, color="#1c7ed6", linestyle=":", linewidth=1, label=f"r_D = {radius:g} mm")
    ax.set_xlabel("target time (ms)", fontsize=8)
    ax.set_ylabel("in-plane error (mm)", fontsize=8)
    ax.set_title("target error", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    ax = axes[1]
    if force_time is not None and len(force_time):
        ax.plot(np.asarray(force_time) * 1000, force_sq_sum, color="#5f3dc4", linewidth=1, label="Σ|u|² over nodes")
        ax.set_yscale(
            "symlog", linthresh=max(1.0, float(np.max(force_sq_sum)) * 1e-4) if np.max(force_sq_sum) > 0 else 1.0
        )
        ax.set_ylabel("Σ|u|² (µN²)", fontsize=8)
        ax2 = ax.twinx()
        ax2.plot(np.asarray(force_time) * 1000, force_max, color="#e67700", linewidth=1, label="max |u|")
        ax2.set_ylabel("max |u| (µN)", fontsize=8)
        ax2.tick_params(labelsize=7)
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper right")
    ax.set_xlabel("time (ms)", fontsize=8)
    ax.set_title("control effort", fontsize=9)
    ax.grid(alpha=0.3)
    if deviation_time is not None:
        ax = axes[2]
        ax.plot(
            np.asarray(deviation_time) * 1000, deviation_max, color="#c2255c", linewidth=1.2, label="max over nodes"
        )
        ax.plot(np.asarray(deviation_time) * 1000, deviation_mean, color="#1098ad", linewidth=1.2, label="mean over "
                                                                                                         "nodes")
        ax.set_xlabel("time (ms)", fontsize=8)
        ax.set_ylabel("|q − q_pilot| (mm)", fontsize=8)
        ax.set_title("deviation from the pilot", fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    for a in axes:
        a.tick_params(labelsize=7)
    fig.suptitle(title, fontsize=11)
    return _save(fig, title)


# ------------------------------------------------------------------ study


def study_bars(
    labels: Sequence[str],
    panels: Sequence[tuple[str, str, Mapping[str, Sequence[float | None]]]],
    *,
    title: str = "Comparison of runs",
    columns: int = 3,
) -> Picture | None:
    """Grouped bar charts, one panel per metric group.

    Parameters
    ----------
    labels : run labels (x axis)
    panels : sequence of (panel title, y label, {series name: value per run, None where missing}),
        optionally with a fourth item, True for a logarithmic y axis
    """
    panels = [p for p in panels if any(v is not None for s in p[2].values() for v in s)]
    if not panels or not labels:
        return None
    columns = max(1, min(columns, len(panels)))
    rows = -(-len(panels) // columns)
    width = max(3.6, 0.55 * len(labels) * max(len(p[2]) for p in panels) + 1.2)
    fig = _figure(width * columns, 3.0 * rows + 0.4)
    axes = np.atleast_1d(fig.subplots(rows, columns, squeeze=False)).reshape(-1)
    x = np.arange(len(labels))
    cmap = ["#1c7ed6", "#d9480f", "#37b24d", "#ae3ec9", "#f59f00", "#0ca678", "#e03131"]
    for ax, (name, ylabel, series, *flag) in zip(axes, panels):
        k = len(series)
        log = bool(flag and flag[0])
        if log:
            ax.set_yscale("log")
        w = 0.8 / max(k, 1)
        for i, (sname, values) in enumerate(series.items()):
            y = np.array([np.nan if v is None else float(v) for v in values])
            ax.bar(x - 0.4 + w * (i + 0.5), y, w, label=sname, color=cmap[i % len(cmap)])
        ax.set_xticks(x, labels, rotation=30 if len(labels) > 3 else 0, ha="right" if len(labels) > 3 else "center",
                      fontsize=7)
        ax.set_title(name, fontsize=9)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3, axis="y")
        if log:
            # bars grow from 1 (a ratio of 1: like the pilot), or from below the smallest value
            values = [float(v) for vals in series.values() for v in vals if v is not None and v > 0]
            ax.set_ylim(bottom=min([1.0] + [0.8 * v for v in values]))
        if k > 1:
            ax.legend(fontsize=7)
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    fig.suptitle(title, fontsize=11)
    return _save(fig, title)
