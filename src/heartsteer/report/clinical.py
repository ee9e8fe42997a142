"""The clinical summary of the patient report and the study page's clinical comparison (§12).

Figures: LV and RV volume curves over the cycle (controlled heart, pilot, images),
bull's-eye plots (AHA 17 segments) of systolic thickening and peak strains, and
Bland-Altman and correlation plots of an index against reference values.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from heartsteer.report.figures import Picture, _figure, _save

__all__ = ["TABLE_ROWS", "agreement", "bland_altman", "bullseyes", "clinical_context", "volume_curves"]

#: (label, ventricle, key, unit, digits) of the summary table.
TABLE_ROWS = [
    ("LV end-diastolic volume", "lv", "edv_ml", "mL", 1), ("LV end-systolic volume", "lv", "esv_ml", "mL", 1),
    ("LV stroke volume", "lv", "sv_ml", "mL", 1), ("LV ejection fraction", "lv", "ef_percent", "%", 1),
    ("LV mass", "lv", "mass_g", "g", 1), ("LV peak ejection rate", "lv", "peak_ejection_ml_s", "mL/s", 0),
    ("LV peak filling rate", "lv", "peak_filling_ml_s", "mL/s", 0),
    ("RV end-diastolic volume", "rv", "edv_ml", "mL", 1), ("RV end-systolic volume", "rv", "esv_ml", "mL", 1),
    ("RV stroke volume", "rv", "sv_ml", "mL", 1), ("RV ejection fraction", "rv", "ef_percent", "%", 1),
    ("RV mass", "rv", "mass_g", "g", 1), ("LV ED frame", "lv", "ed_frame", "", 0),
    ("LV ES frame", "lv", "es_frame", "", 0),
]


def _fmt(v, digits: int) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{digits}f}"


def volume_curves(frame_times: Sequence[float], clinical: Mapping) -> Picture | None:
    """LV and RV volume over the cycle: controlled, pilot and images."""
    t = np.asarray(frame_times, float)
    fig = _figure(9.0, 3.2)
    axes = fig.subplots(1, 2)
    styles = {"controlled": ("controlled heart", "#1c7ed6", "-"), "pilot": ("pilot", "#868e96", "--"),
              "images": ("images (discs)", "#e8590c", "o")}
    drawn = False
    for ax, v in zip(axes, ("lv", "rv")):
        for src, (label, colour, style) in styles.items():
            block = clinical.get(v) if src == "controlled" else (clinical.get(src) or {}).get(v)
            if not block or not block.get("ml_per_frame"):
                continue
            y = np.array([np.nan if x is None else x for x in block["ml_per_frame"]], float)
            if len(y) != len(t):
                continue
            if style == "o":
                ax.plot(t, y, "o", color=colour, label=label, markersize=4)
            else:
                ax.plot(t, y, style, color=colour, label=label)
            drawn = True
        ax.set_title(f"{v.upper()} cavity volume")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("mL")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return _save(fig, "LV and RV volume curves") if drawn else None


def _bullseye(ax, values: Mapping[str, float | None], title: str, cmap: str, vmin: float, vmax: float):
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.patches import Wedge

    norm = Normalize(vmin, vmax)
    cm = ScalarMappable(norm, cmap)
    # rings: basal (1-6) outside, mid (7-12), apical (13-16), apex (17) centre; anterior at the top,
    # septum to the left (the usual view from the apex)
    rings = [(range(1, 7), 1.0, 0.75, 60.0, 60.0), (range(7, 13), 0.75, 0.5, 60.0, 60.0),
             (range(13, 17), 0.5, 0.25, 90.0, 45.0)]
    for segs, r_out, r_in, width, start in rings:
        for k, s in enumerate(segs):
            a0 = start + k * width
            v = values.get(str(s))
            colour = cm.to_rgba(v) if v is not None else "#dee2e6"
            ax.add_patch(Wedge((0, 0), r_out, a0, a0 + width, width=r_out - r_in, facecolor=colour,
                               edgecolor="white", linewidth=1.5))
            mid = math.radians(a0 + width / 2)
            rr = (r_out + r_in) / 2
            ax.text(rr * math.cos(mid), rr * math.sin(mid), f"{s}\n{_fmt(v, 0)}", ha="center", va="center", fontsize=7)
    v = values.get("17")
    ax.add_patch(Wedge((0, 0), 0.25, 0, 360, facecolor=cm.to_rgba(v) if v is not None else "#dee2e6",
                       edgecolor="white"))
    ax.text(0, 0, f"17\n{_fmt(v, 0)}", ha="center", va="center", fontsize=7)
    ax.set_xlim(-1.05, 1.05)
    ax.set_ylim(-1.05, 1.05)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title(title, fontsize=9)
    ax.figure.colorbar(cm, ax=ax, shrink=0.7)


def bullseyes(clinical: Mapping) -> Picture | None:
    """Bull's-eyes of systolic thickening and of the peak circumferential, radial and longitudinal strains."""
    thick = (clinical.get("thickness_mm") or {}).get("aha")
    strain = (clinical.get("strain_percent") or {}).get("aha")
    if not thick or not strain:
        return None
    fig = _figure(13.0, 3.2)
    axes = fig.subplots(1, 4)
    _bullseye(axes[0], {s: v.get("thickening_percent") for s, v in thick.items()}, "systolic thickening (%)",
              "viridis", 0, 80)
    _bullseye(axes[1], {s: v.get("circumferential") for s, v in strain.items()}, "peak circumferential strain (%)",
              "RdBu", -30, 30)
    _bullseye(axes[2], {s: v.get("radial") for s, v in strain.items()}, "peak radial strain (%)", "RdBu", -80, 80)
    _bullseye(axes[3], {s: v.get("longitudinal") for s, v in strain.items()}, "peak longitudinal strain (%)",
              "RdBu", -30, 30)
    return _save(fig, "AHA bull's-eye plots: thickening and peak systolic strain")


def clinical_context(metrics: Mapping | None) -> dict | None:
    """What the report's clinical summary shows, or None without a ``clinical`` block."""
    c = (metrics or {}).get("clinical")
    if not c:
        return None
    rows = []
    for label, v, key, unit, digits in TABLE_ROWS:
        rows.append({"name": label, "unit": unit,
                     "controlled": _fmt((c.get(v) or {}).get(key), digits),
                     "images": _fmt(((c.get("images") or {}).get(v) or {}).get(key), digits),
                     "pilot": _fmt(((c.get("pilot") or {}).get(v) or {}).get(key), digits)})
    g = (c.get("strain_percent") or {}).get("global") or {}
    regional = [{"name": f"global peak {k} strain", "value": _fmt(g.get(k), 1), "unit": "%"}
                for k in ("circumferential", "radial", "longitudinal")]
    regional += [{"name": "LV twist (model-predicted)", "value": _fmt(c.get("twist_deg"), 1), "unit": "°"},
                 {"name": "LV torsion (model-predicted)", "value": _fmt(c.get("torsion_deg_per_cm"), 2),
                  "unit": "°/cm"}]
    return {"rows": rows, "regional": regional, "conventions": c.get("conventions") or {},
            "volumes": volume_curves(metrics.get("frame_times_s") or [], c), "bullseyes": bullseyes(c)}


def agreement(model: Sequence[float], reference: Sequence[float]) -> dict:
    """Bias (mean of model − reference), 95 % limits of agreement (bias ± 1.96 SD), Pearson r, n."""
    a = np.asarray(model, float)
    b = np.asarray(reference, float)
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    n = int(len(a))
    if n == 0:
        return {"n": 0, "bias": None, "loa_low": None, "loa_high": None, "r": None}
    d = a - b
    bias = float(d.mean())
    sd = float(d.std(ddof=1)) if n > 1 else 0.0
    r = float(np.corrcoef(a, b)[0, 1]) if n > 2 and a.std() > 0 and b.std() > 0 else None
    return {"n": n, "bias": bias, "loa_low": bias - 1.96 * sd, "loa_high": bias + 1.96 * sd, "r": r}


def bland_altman(
    pairs: Mapping[str, tuple[Sequence[float], Sequence[float]]], unit: Mapping[str, str]
) -> Picture | None:
    """For each index: a Bland-Altman plot (difference against mean, bias and limits of agreement)
    and a correlation plot (model against reference, identity line, r)."""
    keys = [k for k, (a, b) in pairs.items() if agreement(a, b)["n"] > 0]
    if not keys:
        return None
    fig = _figure(8.0, 2.6 * len(keys))
    axes = np.atleast_2d(fig.subplots(len(keys), 2))
    for row, key in zip(axes, keys):
        a, b = (np.asarray(x, float) for x in pairs[key])
        ok = np.isfinite(a) & np.isfinite(b)
        a, b = a[ok], b[ok]
        st = agreement(a, b)
        u = unit.get(key, "")
        ax = row[0]
        ax.scatter((a + b) / 2, a - b, s=18, color="#1c7ed6")
        for y, style in ((st["bias"], "-"), (st["loa_low"], "--"), (st["loa_high"], "--")):
            ax.axhline(y, color="#e8590c", linestyle=style, linewidth=1)
        ax.set_title(f"{key}: bias {st['bias']:.2f}, LoA [{st['loa_low']:.2f}, {st['loa_high']:.2f}] {u}", fontsize=8)
        ax.set_xlabel(f"mean of model and reference ({u})", fontsize=8)
        ax.set_ylabel(f"model − reference ({u})", fontsize=8)
        ax.grid(alpha=0.3)
        ax = row[1]
        ax.scatter(b, a, s=18, color="#1c7ed6")
        lo, hi = float(min(a.min(), b.min())), float(max(a.max(), b.max()))
        pad = 0.05 * (hi - lo or 1.0)
        ax.plot([lo - pad, hi + pad], [lo - pad, hi + pad], color="#868e96", linewidth=1)
        r = "n/a" if st["r"] is None else f"{st['r']:.3f}"
        ax.set_title(f"{key}: r = {r} (n = {st['n']})", fontsize=8)
        ax.set_xlabel(f"reference ({u})", fontsize=8)
        ax.set_ylabel(f"model ({u})", fontsize=8)
        ax.grid(alpha=0.3)
    return _save(fig, "Bland-Altman and correlation plots of the clinical indices")
