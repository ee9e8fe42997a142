"""Segment the ventricles of a short-axis cine stack with OpenCV (ARCHITECTURE §1, §5).

Pure arrays in and out: :func:`segment_stack` takes a
:class:`~heartsteer.imaging.stack.SliceStack` and returns a
:class:`Segmentation` with, per slice and frame, an ACDC label map
(0 background, 1 RV cavity, 2 LV myocardium, 3 LV cavity) and the contours
biv-me works with, in pixel and patient coordinates.

Method
------
1. *Heart and long axis.* The first temporal harmonic of each cine marks what
   beats; bright round blobs near it are LV candidates (a blob with a comparable
   one beside it on its LV side, across the septum, counts as the RV), and a
   RANSAC line through one candidate per slice of one run of consecutive slices
   is the LV long axis. A slice with no blob near it (a basal pool merged with the
   outflow tract or an atrium, a faint apical one) is tried from the line's point, and
   kept only where it continues a neighbour's ring (step 6).
2. *End-diastolic LV*, in polar coordinates about the LV centre, found again
   about the cavity's area centroid until that stays put (the long axis may
   cross a slice well off its cavity). The thresholded blood pool (holes
   filled, convex hull: papillary muscles count as cavity) bounds the cavity
   from inside. The epicardium is the outer edge of the dark myocardial
   ring: circular dynamic programming over
   the rays (edge strength, a cost for passing an earlier edge, smoothness,
   a pull toward the expected wall), refined to the ``epi_level`` crossing of
   the dark-to-bright rise, or, where the outside is darker (lung), of the
   bright-to-dark fall. The endocardium is the smooth upper envelope
   (quantile DP) of how far each ray stays brighter than the compact
   myocardium (``endo_level``): trabeculae count as cavity. In the ``edge``
   convention it is then moved in by half the measured edge width, to the
   half-height of the blood-to-myocardium step.
3. *Every frame* is segmented against the end-diastolic result (intensity
   levels, the cavity's outer bound, the myocardial area that predicts the
   epicardium from the endocardium, the edge width), so that no error is
   carried from frame to frame; radii are then smoothed over the cycle.
4. *RV.* The bright region just outside the LV epicardium, in the
   anatomical RV direction at end-diastole and inside the end-diastolic
   cavity afterwards, re-thresholded halfway to its own blood level; grey
   bands between it and the septum (trabeculae, septal band) join it. Its
   outline, moved onto the blood-to-wall edge, splits where it faces the LV
   into the septum (the septum's RV side, which the LV epicardium follows
   where the two are close) and the free wall; the junctions are the
   insertion points. Masks are smoothed over time through signed distances.
5. *Long-axis views* (:func:`segment_long_axis`, DICOM studies): where each
   frame's short-axis contours cross a view, they seed its LV cavity and measure its
   blood, myocardium and wall; the view adds the apex beyond the last short-axis
   slice, the walls between slices and the walls above the most basal one up to
   the valves' annulus (:mod:`heartsteer.imaging.segment.lax`).
6. *Checks.* A basal slice whose end-diastolic myocardial ring the valve plane
   opens (``min_ring_fraction``) keeps, in every frame, its LV endocardium alone, as an
   open arc over the rays where the wall runs unbroken (``min_arc_fraction``), when
   that arc continues a closed ring at most two slices away (its centre and radius,
   :func:`_check_arcs`); the epicardium of such an obliquely cut wall and the RV are
   not drawn. On a slice closed at end-diastole, a frame whose ring breaks (the base
   leaving it in systole) or whose cavity wandered off gets no contours, and so does
   one that is not joined to end-diastole by found frames (a basal slice's atrium in
   systole); a slice with no usable end-diastolic LV, or whose end-diastolic
   cavity is far greyer than the stack's (the cavity's tip beyond the apex), is
   skipped with the reason. Too few usable slices raise
   :class:`~heartsteer.errors.InputError` naming them.

Contours are ordered closed curves (or open arcs) with about one point per
pixel of arc length; :data:`CONTOUR_KINDS` lists them and
:data:`GP_CONTOUR_TYPES` their biv-me names.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, fields

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from heartsteer.errors import ConfigError, InputError
from heartsteer.imaging.contours import resample_closed, resample_open
from heartsteer.imaging.metrics import join_open_arcs
from heartsteer.imaging.segment.lax import Crossings, segment_lax_frame
from heartsteer.imaging.segment.locate import in_plane_direction, locate_long_axis, robust_scale, slice_to_slice
from heartsteer.imaging.segment.lv import LvFrame, segment_lv_frame
from heartsteer.imaging.segment.masks import fill_polygon, mask_outline
from heartsteer.imaging.segment.polar import (
    longest_run,
    points_to_polar,
    polar_centroid,
    polar_sample,
    polar_to_points,
)
from heartsteer.imaging.segment.rv import segment_rv_frame, split_outline
from heartsteer.imaging.stack import Slice, SliceContour, SliceStack
from heartsteer.options import check, from_mapping, json_schema, opt

#: Contour kinds of a frame. Closed: lv_endocardium, lv_epicardium, rv_endocardium.
#: Open: lv_epicardium_free (the epicardium without the septal arc, biv-me's
#: SAX_LV_EPICARDIAL), rv_freewall (insertion A to B), rv_septum (B back to A).
#: rv_inserts holds the two insertion points.
CONTOUR_KINDS = (
    "lv_endocardium",
    "lv_epicardium",
    "lv_epicardium_free",
    "rv_endocardium",
    "rv_freewall",
    "rv_septum",
    "rv_inserts",
)
CLOSED_KINDS = frozenset({"lv_endocardium", "lv_epicardium", "rv_endocardium"})

#: biv-me contour type of each kind written to GP files (ARCHITECTURE §5).
GP_CONTOUR_TYPES = {
    "lv_endocardium": "SAX_LV_ENDOCARDIAL",
    "lv_epicardium_free": "SAX_LV_EPICARDIAL",
    "rv_freewall": "SAX_RV_FREEWALL",
    "rv_septum": "SAX_RV_SEPTUM",
    "rv_inserts": "RV_INSERT",
}

LABEL_RV, LABEL_MYO, LABEL_LV = 1, 2, 3


@dataclass(frozen=True)
class SegmentOptions:
    """Parameters of :func:`segment_stack` (the ``segment:`` section); every one has a default that suits cine bSSFP.

    Lengths are in mm unless the name says px; levels are fractions of the
    blood-to-myocardium intensity contrast (0 = myocardium, 1 = blood). Each field's
    meaning and bounds are given where it is declared (:func:`heartsteer.options.opt`);
    :data:`SEGMENT_SCHEMA` is generated from them. Building the options checks them
    (:class:`~heartsteer.errors.ConfigError` naming ``segment.<key>``).
    """

    ed_frame: int | None = opt(None,
        "End-diastolic frame; None uses ``stack.ed_frame`` (else 0).",
        minimum=0, nullable=True)
    n_angles: int = opt(96,
        "Rays of the polar analysis (96: 3.75° steps).",
        minimum=16)
    smoothing_px: float = opt(0.7,
        "Gaussian σ applied to each frame before analysis.")
    roi_mm: float = opt(70.0,
        "Radius around the beating region searched for the LV.",
        exclusive_minimum=0)
    min_lv_radius_mm: float = opt(4.0,
        "Smallest plausible end-diastolic LV blood-pool radius.")
    max_lv_radius_mm: float = opt(45.0,
        "Largest plausible end-diastolic LV blood-pool radius.",
        exclusive_minimum=0)
    line_tolerance_mm: float = opt(12.0,
        "Largest distance of a slice's LV centre from the fitted long axis.",
        exclusive_minimum=0)
    blood_level: float = opt(0.5,
        "Threshold that separates blood from myocardium.",
        minimum=0, maximum=1)
    endo_level: float = opt(0.2,
        "Level below which a sample counts as compact myocardium (endocardium).",
        minimum=0, maximum=1)
    endo_quantile: float = opt(0.9,
        "Envelope quantile of the endocardium: how strongly it follows the outermost reach of the blood rather "
        "than papillary indentations.",
        minimum=0, maximum=1)
    endo_smoothness: float = opt(1.0,
        "Smoothness weight of the endocardium along the angles.")
    contour_convention: str = opt("edge",
        "Where the myocardial contours lie. ``\"edge\"``: on the tissue boundaries (half height of the blurred "
        "intensity step), as label maps and the phantom's exact contours do. ``\"bivme\"``: on the outermost pixels"
        " of the myocardium, as biv-me's guide points lie (a little toward the myocardium: the LV "
        "endocardium at the dark foot of the blood-to-myocardium edge, the epicardium at 20 % of the outer rise).",
        choices=("edge", "bivme"))
    min_wall_mm: float = opt(3.0,
        "Smallest LV wall thickness (below max_wall_mm).",
        exclusive_minimum=0)
    max_wall_mm: float = opt(20.0,
        "Largest LV wall thickness.",
        exclusive_minimum=0)
    wall_mm: float = opt(8.0,
        "Initial guess of the LV wall thickness.",
        exclusive_minimum=0)
    epi_prior_weight: float = opt(0.3,
        "Weight of the pull toward the expected epicardium.")
    epi_prior_px: float = opt(3.0,
        "Scale (px) of the pull toward the expected epicardium.",
        exclusive_minimum=0)
    epi_smoothness: float = opt(0.3,
        "Smoothness weight of the epicardium along the angles.")
    falling_edge_weight: float = opt(0.5,
        "Weight of bright-to-dark epicardial edges (lung) relative to dark-to-bright ones (fat, RV).")
    passed_edge_weight: float = opt(0.5,
        "Cost of placing the epicardium beyond an edge, per unit of that edge's strength: the epicardium is the "
        "first clear edge outside the wall.")
    epi_refine_px: float = opt(2.0,
        "Search half-width (px) of the epicardium's refinement onto the rise.")
    angular_smoothing: float = opt(1.5,
        "Gaussian σ (in rays) of the final radii.")
    track_px: float = opt(3.0,
        "How far beyond the end-diastolic cavities any frame's cavities may reach.")
    temporal_sigma_ms: float = opt(30.0,
        "Gaussian σ, in ms of the images' own frame times, of the smoothing over the cycle (0 to disable). In "
        "time, not frames: frames further apart than 4 σ (the end-diastole and end-systole of a two-frame study) "
        "do not mix. It smooths shape, not size: each frame's LV endo- and epicardium and RV cavity keep the area"
        " they had before (so end-systole is not pulled toward its neighbours).",
        minimum=0)
    periodic: bool = opt(True,
        "Whether time wraps around the image cycle (:attr:`Slice.cycle`: DICOM NominalInterval, else the frames' "
        "count times their interval), so that the last frames of the cycle and the first smooth each other.")
    min_ring_fraction: float = opt(0.95,
        "Fraction of rays that must find a dark myocardial wall beyond the cavity; below it the frame is at the "
        "valves or outflow tract.",
        minimum=0, maximum=1)
    min_arc_fraction: float = opt(0.6,
        "A slice whose end-diastolic ring is broken (below min_ring_fraction: the valve plane cuts it, the cavity"
        " opens into the atrium or the outflow tract) keeps its LV endocardium, alone, as an open arc over the"
        " rays that find the wall when they run unbroken over at least this fraction of the rays (as biv-me"
        " contours it), in every frame where that holds, and only where the arc continues the closed ring of a"
        " slice at most two away (centre and radius). Below it the slice (or frame) is skipped; a ring that"
        " breaks only after end-diastole is never drawn open. At min_ring_fraction or above: no arcs.",
        minimum=0, maximum=1)
    max_centre_shift: float = opt(0.5,
        "Largest in-plane move of the LV cavity centre from end-diastole, as a fraction of the end-diastolic "
        "cavity radius.")
    min_blood_contrast: float = opt(0.7,
        "A cavity at least half its end-diastolic area must be this bright (fraction of the end-diastolic blood-"
        "to-myocardium contrast); greyer, it is a chamber cut across the valve plane.",
        minimum=0, maximum=1)
    min_slice_contrast: float = opt(0.5,
        "A slice's end-diastolic blood-to-myocardium contrast must be at least this fraction of the median over "
        "the stack's segmented slices (three or more); greyer, its cavity is the partial-volumed tip beyond the "
        "apex and the slice is skipped.",
        minimum=0, maximum=1)
    rv_level: float = opt(0.3,
        "Threshold that separates RV blood from the walls.",
        minimum=0, maximum=1)
    rv_min_peak: float = opt(0.55,
        "Level that the brightest tenth of an RV candidate must reach (blood, not partial-volumed wall or fat).",
        minimum=0, maximum=1)
    max_rv_extent_mm: float = opt(70.0,
        "Largest distance of RV blood from the LV epicardium.",
        exclusive_minimum=0)
    septum_contact_mm: float = opt(3.0,
        "Gap between the RV septum and the LV epicardium below which the LV epicardium is moved onto the septum's"
        " RV side (one curve for both).",
        exclusive_minimum=0)
    min_septum_contact_px: int = opt(4,
        "Least contact (pixels, within ``rv_gap_mm`` of the LV) of an end-diastolic RV candidate with the septum.")
    min_rv_area_mm2: float = opt(20.0,
        "Smallest RV cavity.")
    rv_closing_mm: float = opt(3.0,
        "Closing radius that merges RV trabeculae into the cavity.")
    rv_gap_mm: float = opt(6.0,
        "RV blood within ``rv_gap_mm`` of the LV epicardium meets the septum; a band between them brighter than "
        "``rv_gap_level`` (not compact myocardium: trabeculae, septal band) is RV cavity.")
    rv_gap_level: float = opt(0.2,
        "RV blood within ``rv_gap_mm`` of the LV epicardium meets the septum; a band between them brighter than "
        "``rv_gap_level`` (not compact myocardium: trabeculae, septal band) is RV cavity.",
        minimum=0, maximum=1)
    rv_contour_smoothing_px: float = opt(1.5,
        "Gaussian σ along the RV outline, px.")
    rv_direction_lps: tuple[float, float, float] | None = opt((-1.0, -1.0, 0.0),
        "Expected direction from the LV to the RV in patient coordinates (anatomy: right-anterior, ``(-1, -1, "
        "0)`` in LPS); only a soft prior at end-diastole. None disables it.",
        nullable=True)
    min_slices: int = opt(3,
        "Fewest usable slices before :func:`segment_stack` raises InputError.",
        minimum=1)
    long_axis: bool = opt(True,
        "Also segment the long-axis views the input has (DICOM studies), guided by the short-axis result "
        "(:func:`segment_long_axis`).")
    lax_apex_reach_mm: float = opt(40.0,
        "How far beyond the most apical short-axis ring a long-axis view's LV (or RV) may reach.",
        exclusive_minimum=0)
    lax_base_reach_mm: float = opt(25.0,
        "How far above the most basal short-axis ring a long-axis view's LV walls are followed toward the valves'"
        " annulus, where the dark myocardium ends (0: the contours stop at the ring).",
        minimum=0)
    lax_agreement_mm: float = opt(8.0,
        "Largest distance of a short-axis crossing from the long-axis contour found; farther, the frame's contour"
        " is dropped (a leak or a wrong edge). The views and the short-axis stack come from different breath-"
        "holds: on the real study they disagree by nearly this much where both contours are right.",
        exclusive_minimum=0)
    lax_rv_agreement_mm: float = opt(6.0,
        "The same for the RV, whose long-axis cavity (trabeculated, greyer toward its apex) is found less "
        "reliably: a partial region must not pass.",
        exclusive_minimum=0)

    def __post_init__(self) -> None:
        check(self, "segment")
        if self.min_wall_mm >= self.max_wall_mm:
            raise ConfigError(f"config key segment.min_wall_mm: {self.min_wall_mm!r} must be below max_wall_mm "
                              f"({self.max_wall_mm!r})")
        if self.rv_direction_lps is not None and not any(self.rv_direction_lps):
            raise ConfigError(f"config key segment.rv_direction_lps: {list(self.rv_direction_lps)!r} has no "
                              f"direction (null disables it)")

    @property
    def endo_blur_correction(self) -> float:
        """Fraction of half the edge width by which the endocardium moves from the edge's foot to its middle."""
        return 1.0 if self.contour_convention == "edge" else 0.0

    @property
    def epi_level(self) -> float:
        """Fraction of the wall's outer step (from the wall's side) at which the epicardium is placed."""
        return 0.5 if self.contour_convention == "edge" else 0.2

    @classmethod
    def from_mapping(cls, values: dict | None) -> SegmentOptions:
        """Options from a ``segment:`` mapping (:func:`heartsteer.options.from_mapping`; unknown keys are an
        error naming them)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(str(k) for k in set(values or {}) - known)
        if unknown:
            renamed = (" (temporal_sigma, in frames, is now temporal_sigma_ms, in ms)"
                       if "temporal_sigma" in unknown else "")
            raise ConfigError(f"config key segment.{unknown[0]}: unknown segment option(s) {', '.join(unknown)}"
                              f"{renamed}; "
                              f"known: {', '.join(sorted(known))}")
        return from_mapping(cls, values, "segment")


#: JSON-Schema of the ``segment:`` options (besides the CLI's method and guidepoints), generated from
#: :class:`SegmentOptions`.
SEGMENT_SCHEMA = json_schema(SegmentOptions, title="segment")


@dataclass(frozen=True, eq=False)
class SliceSegmentation:
    """The segmentation of one slice over the cycle.

    Attributes
    ----------
    slice_id : int
    status : str
        ``"ok"`` or ``"skipped"``.
    reason : str
        Why the slice was skipped (empty when ok).
    labels : ndarray of shape (F, rows, cols), uint8
        ACDC label maps (all zero for a skipped slice or frame).
    contours : list of dict
        Per frame, contour kind (:data:`CONTOUR_KINDS`) to ``(n, 2)`` pixel
        ``(row, col)`` points; a frame without ventricles has an empty dict.
    frame_notes : list of str
        Per frame, why contours are missing or open ('' when complete).
    open_lv : list of bool
        Per frame, whether its LV endocardium is an open arc (a basal slice that the valve
        plane cuts: :attr:`SegmentOptions.min_arc_fraction`); empty: none is.
    """

    slice_id: int
    status: str
    reason: str
    labels: NDArray[np.uint8]
    contours: list[dict[str, NDArray[np.float64]]]
    frame_notes: list[str] = field(default_factory=list)
    open_lv: list[bool] = field(default_factory=list)

    def lv_open(self, frame: int) -> bool:
        """Whether frame ``frame``'s LV endocardium is an open arc."""
        return frame < len(self.open_lv) and bool(self.open_lv[frame])

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass(frozen=True, eq=False)
class Segmentation:
    """Label maps and contours of a whole stack (see :func:`segment_stack`)."""

    stack: SliceStack
    slices: list[SliceSegmentation]
    method: str = "opencv"

    def by_id(self, slice_id: int) -> SliceSegmentation:
        for s in self.slices:
            if s.slice_id == slice_id:
                return s
        raise KeyError(slice_id)

    @property
    def ok_slice_ids(self) -> list[int]:
        return [s.slice_id for s in self.slices if s.ok]

    @property
    def skipped(self) -> dict[int, str]:
        """Skipped slice ids and their reasons."""
        return {s.slice_id: s.reason for s in self.slices if not s.ok}

    def contour(
        self, slice_id: int, frame: int, kind: str, *, space: str = "pixel"
    ) -> NDArray[np.float64] | None:
        """One contour: ``(n, 2)`` pixel (row, col) or ``(n, 3)`` patient mm; None when absent."""
        if kind not in CONTOUR_KINDS:
            raise ValueError(f"unknown contour kind {kind!r}; expected one of {CONTOUR_KINDS}")
        if space not in ("pixel", "patient"):
            raise ValueError(f"space must be 'pixel' or 'patient', got {space!r}")
        pts = self.by_id(slice_id).contours[frame].get(kind)
        if pts is None:
            return None
        return self.stack.by_id(slice_id).pixel_to_patient(pts) if space == "patient" else pts

    def iter_contours(self, *, space: str = "pixel"):
        """Yield ``(slice_id, frame, kind, points)`` for every contour present."""
        for s in self.slices:
            sl = self.stack.by_id(s.slice_id)
            for f, d in enumerate(s.contours):
                for kind in CONTOUR_KINDS:
                    if kind in d:
                        p = d[kind]
                        yield s.slice_id, f, kind, (sl.pixel_to_patient(p) if space == "patient" else p)


# --------------------------------------------------------------------------- per-slice pipeline


@dataclass
class _SliceWork:
    lv: list[LvFrame | None]
    rv_masks: list[NDArray[np.uint8] | None]
    notes: list[str]
    smoothed: list[NDArray[np.float32]]
    arcs: list[NDArray[np.bool_] | None]
    from_line: bool = False   # started from the long axis's point, no blob found there


#: How far beyond the endocardium (px) :func:`_ring_rays` starts to look for the wall.
RING_SKIP_PX = 1.25


def _ring_rays(
    sm: NDArray[np.float32], lv: LvFrame, angles, px_mm: float, opts: SegmentOptions, levels: tuple[float, float]
) -> NDArray[np.bool_]:
    """The rays with a dark myocardial wall just beyond the endocardium.

    ``levels`` are the (blood, myocardium) intensities of end-diastole, so
    that a grey ring of other tissue (atria, vessels above the base) does
    not pass for myocardium.
    """
    radii = np.arange(0.0, float(lv.endo.max()) + opts.min_wall_mm / px_mm + 3.0, 0.5)
    prof = polar_sample(sm, lv.centre, angles, radii)
    blood, myo = levels
    level = myo + 0.4 * (blood - myo)
    # skip the blurred edge itself, then look one minimal wall thickness out. The skip is
    # RING_SKIP_PX: the pixel this test always skipped, plus the quarter pixel by which the
    # endocardium used to lie further out on average (its envelope was rounded out to the
    # profile's radial samples), so that the gate stays about where it was
    start = lv.endo + RING_SKIP_PX
    band = (radii[None, :] >= start[:, None]) & (radii[None, :] <= start[:, None] + opts.min_wall_mm / px_mm)
    n = np.maximum(band.sum(axis=1), 1)
    dark = ((prof < level) & band).sum(axis=1) / n
    return dark >= 0.6


#: Gaps of at most this many rays inside a basal arc's wall are noise, not the valve plane.
ARC_GAP_RAYS = 2


def wall_arc(rays: NDArray[np.bool_], min_fraction: float) -> NDArray[np.bool_] | None:
    """The rays of the longest unbroken run of wall rays, going round (gaps of at most
    :data:`ARC_GAP_RAYS` rays bridged), when it covers at least ``min_fraction`` of the
    rays; else None. All rays: all of them."""
    rays = np.asarray(rays, bool)
    n = len(rays)
    if rays.all():
        return rays.copy()
    if not rays.any():
        return None
    # start at the longest run without wall: no wall run wraps round, and no hole is cut in two
    off = ~rays
    starts = np.flatnonzero(off & ~np.roll(off, 1))
    lengths = [int(np.argmin(np.roll(off, -a))) for a in starts]
    k = int(starts[int(np.argmax(lengths))])
    r = np.roll(rays, -k)
    idx = np.flatnonzero(r)
    for a, b in zip(idx[:-1], idx[1:]):
        if b - a <= ARC_GAP_RAYS + 1:
            r[a:b] = True
    best = longest_run(r)
    if best is None or best.stop - best.start < max(min_fraction * n, 2):
        return None
    out = np.zeros(n, bool)
    out[best] = True
    return np.roll(out, k)


def arc_order(arc: NDArray[np.bool_]) -> NDArray[np.int64]:
    """The rays of a :func:`wall_arc` in order round it, from one end to the other."""
    n = len(arc)
    if arc.all():
        return np.arange(n)
    start = int(np.flatnonzero(arc & ~np.roll(arc, 1))[0])
    return (start + np.arange(int(arc.sum()))) % n


def _bridge_gap(lv: LvFrame, arc: NDArray[np.bool_]) -> None:
    """Across the rays off a basal arc (the valve plane's gap), the endo- and epicardial radii
    linear in angle between the arc's ends, in place: the blood beyond the gap (atrium, outflow
    tract) is not the LV's, and the smoothing over the cycle and the later frames' priors are
    then not pulled by it."""
    order = arc_order(arc)
    n, m = len(arc), len(order)
    if m == n:
        return
    gap = (order[-1] + 1 + np.arange(n - m)) % n
    t = (np.arange(n - m) + 1.0) / (n - m + 1.0)
    for name in ("endo", "epi"):
        r = getattr(lv, name).copy()
        r[gap] = (1 - t) * r[order[-1]] + t * r[order[0]]
        setattr(lv, name, r)


def _cavity_level(sm: NDArray[np.float32], lv: LvFrame, angles) -> float:
    """Median intensity of the inner part of the LV cavity."""
    radii = np.arange(0.0, float(lv.endo.max()), 0.5)
    prof = polar_sample(sm, lv.centre, angles, radii)
    inner = prof[radii[None, :] < 0.7 * lv.endo[:, None]]
    return float(np.median(inner)) if inner.size else float(lv.blood)


def time_weights(times: ArrayLike, sigma: float, cycle: float | None = None) -> NDArray[np.float64]:
    """Gaussian weights between frames by their time apart: ``w_ij = exp(-Δt²/2σ²)``, 0 beyond 4σ.

    Parameters
    ----------
    times : array_like of shape (F,), s
        Frame times.
    sigma : float, s
        Gaussian σ (> 0).
    cycle : float, s, optional
        When given, time wraps around it: ``Δt = min(|t_i - t_j|, cycle - |t_i - t_j|)``.

    Returns
    -------
    ndarray of shape (F, F)
        Symmetric, ones on the diagonal.
    """
    t = np.asarray(times, float).reshape(-1)
    d = np.abs(t[:, None] - t[None, :])
    if cycle is not None:
        d = np.minimum(d, np.abs(float(cycle) - d))
    w = np.exp(-0.5 * (d / float(sigma)) ** 2)
    w[d > 4.0 * float(sigma)] = 0.0
    return w


def _smooth_over_time(values: list[NDArray | None], weights: NDArray[np.float64] | None) -> list[NDArray | None]:
    """Weighted average over frames (:func:`time_weights`) of per-frame arrays, skipping missing frames."""
    ok = [v is not None for v in values]
    if weights is None or sum(ok) < 2:
        return values
    shape = next(v for v in values if v is not None).shape
    stackv = np.stack([v if v is not None else np.zeros(shape) for v in values]).astype(float)
    w = weights * np.array(ok, float)[None, :]
    num = np.tensordot(w, stackv, axes=(1, 0))
    out = num / np.maximum(w.sum(axis=1), 1e-12).reshape((-1,) + (1,) * len(shape))
    return [out[i] if ok[i] else None for i in range(len(values))]


def _slice_time_weights(sl: Slice, opts: SegmentOptions) -> NDArray[np.float64] | None:
    """The smoothing weights of a slice's frames, or None when smoothing is off."""
    if opts.temporal_sigma_ms <= 0 or sl.n_frames < 2:
        return None
    return time_weights(sl.frame_times, opts.temporal_sigma_ms / 1000.0, sl.cycle if opts.periodic else None)


def _signed_distance(mask: NDArray[np.uint8]) -> NDArray[np.float32]:
    inside = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 3)
    outside = cv2.distanceTransform((mask == 0).astype(np.uint8), cv2.DIST_L2, 3)
    return (inside - outside).astype(np.float32)


#: At most this many re-centrings of the end-diastolic LV on its cavity's centroid: the first
#: always, the others while the centroid moves RECENTRE_TOLERANCE_PX pixels or more.
RECENTRE_ROUNDS = 3
RECENTRE_TOLERANCE_PX = 1.0


def _segment_slice(
    sl: Slice,
    images: NDArray[np.float32],
    centre: NDArray[np.float64],
    radius: float,
    ed: int,
    opts: SegmentOptions,
) -> tuple[_SliceWork | None, str]:
    px = float(np.mean(sl.pixel_spacing))
    angles = np.arange(opts.n_angles) * (2 * np.pi / opts.n_angles)
    n_f = images.shape[0]
    sm_all = [cv2.GaussianBlur(im, (0, 0), opts.smoothing_px) if opts.smoothing_px > 0 else im for im in images]
    lv_ed = segment_lv_frame(images[ed], centre, angles, px_mm=px, prior=None, wall_area=None,
                             init_radius=radius, opts=opts)
    if lv_ed is None:
        return None, "no LV blood pool at the long axis in end-diastole"
    # re-centre on the cavity and redo, so that rays meet the walls squarely; from a start far
    # off the centre the cavity found is itself off, and one centroid goes only part of the way
    for k in range(RECENTRE_ROUNDS):
        c2 = polar_centroid(lv_ed.centre, angles, lv_ed.endo)
        if k and np.linalg.norm(c2 - lv_ed.centre) < RECENTRE_TOLERANCE_PX:
            break
        lv2 = segment_lv_frame(images[ed], c2, angles, px_mm=px, prior=None, wall_area=None,
                               init_radius=float(lv_ed.endo.mean()), opts=opts)
        if lv2 is None:
            break
        lv_ed = lv2
    ed_levels = (lv_ed.blood, lv_ed.myo)
    arcs: list[NDArray[np.bool_] | None] = [None] * n_f
    rays = _ring_rays(sm_all[ed], lv_ed, angles, px, opts, ed_levels)
    if rays.mean() < opts.min_ring_fraction:
        arcs[ed] = wall_arc(rays, opts.min_arc_fraction)
        if arcs[ed] is None:
            return None, (f"no closed myocardial ring in end-diastole ({rays.mean():.0%} of rays; valve plane or "
                          "outflow tract)")
        _bridge_gap(lv_ed, arcs[ed])
    wall_area = ndimage.gaussian_filter1d(lv_ed.epi**2 - lv_ed.endo**2, 4.0, mode="wrap")
    lvs: list[LvFrame | None] = [None] * n_f
    notes = [""] * n_f
    for f in range(n_f):
        lv = lv_ed if f == ed else segment_lv_frame(
            images[f], lv_ed.centre, angles, px_mm=px, prior=lv_ed, wall_area=wall_area, init_radius=0.0, opts=opts
        )
        if lv is None:
            notes[f] = "no LV cavity found"
            continue
        if f != ed:
            shift = float(np.linalg.norm(lv.centre - lv_ed.centre))
            if shift > opts.max_centre_shift * float(np.mean(lv_ed.endo)):
                notes[f] = f"LV cavity {shift * px:.0f} mm away from its end-diastolic place: not the ventricle"
                continue
            rays = _ring_rays(sm_all[f], lv, angles, px, opts, ed_levels)
            if rays.mean() < opts.min_ring_fraction:
                # only a slice the valve plane cuts at end-diastole is contoured open: one whose ring
                # breaks later is one the base leaves in systole (the real study's Se1)
                arcs[f] = wall_arc(rays, opts.min_arc_fraction) if arcs[ed] is not None else None
                if arcs[f] is None:
                    notes[f] = f"myocardial ring broken ({rays.mean():.0%} of rays): valve plane or outflow tract"
                    continue
                _bridge_gap(lv, arcs[f])
            # a large cavity of grey blood is a chamber cut across the valve plane, not the LV
            # (a small apical cavity in systole is grey from partial volume and is kept)
            level = _cavity_level(sm_all[f], lv, angles)
            big = np.mean(lv.endo**2) >= 0.5 * np.mean(lv_ed.endo**2)
            if big and level - lv_ed.myo < opts.min_blood_contrast * (lv_ed.blood - lv_ed.myo):
                notes[f] = "cavity not bright like the end-diastolic blood: valve plane"
                continue
        lvs[f] = lv
    for f in range(n_f):
        if lvs[f] is None:
            arcs[f] = None
        elif arcs[f] is not None:
            notes[f] = (f"LV ring open at the valve plane ({arcs[f].mean():.0%} of rays): its endocardium "
                        "is an open arc; no epicardium or RV drawn")
    _keep_run_through_ed(lvs, notes, ed, opts.periodic)
    weights = _slice_time_weights(sl, opts)
    _smooth_lv(lvs, weights)
    # RV: end-diastole with the direction prior, then every frame inside its envelope
    direction = None if opts.rv_direction_lps is None else in_plane_direction(sl, opts.rv_direction_lps)
    rv_masks: list[NDArray[np.uint8] | None] = [None] * n_f
    lv_e = lvs[ed]
    rv_ed = None
    if lv_e is not None and arcs[ed] is None:
        rv_ed = segment_rv_frame(sm_all[ed], lv_e.centre, lv_e.epi, angles, blood=lv_e.blood, myo=lv_e.myo,
                                 px_mm=px, prior=None, direction=direction, opts=opts)
    for f in range(n_f):
        lv = lvs[f]
        if lv is None or rv_ed is None or arcs[f] is not None:
            if lv is not None and arcs[f] is None:
                notes[f] = ("no RV found" if arcs[ed] is None
                            else "the end-diastolic LV ring is open: no epicardium or RV drawn")
            continue
        rv = rv_ed if f == ed else segment_rv_frame(
            sm_all[f], lv.centre, lv.epi, angles, blood=lv.blood, myo=lv.myo, px_mm=px, prior=rv_ed,
            direction=direction, opts=opts,
        )
        if rv is None:
            notes[f] = "no RV found"
            continue
        rv_masks[f] = rv
    rv_masks = _smooth_masks(rv_masks, weights)
    return _SliceWork(lvs, rv_masks, notes, sm_all, [a if lv is not None else None for a, lv in zip(arcs, lvs)]), ""


#: An open basal arc (or a slice found from the long axis's point) is kept only next to a closed
#: ring, at most this many slices away in the same frame, that it continues: its centre within
#: :data:`ARC_CENTRE_TOLERANCE` of that ring's mean endocardial radius, and its radius (mean over
#: the arc's rays) at most :data:`ARC_RADIUS_RATIO` times that ring's. Chosen on the tune seeds
#: 1-20 (bench/population.py --segment-only): on the arcs more than 1 mm from the truth the centre
#: lay a median 0.37 radii off and the radius was 1.16 times the ring's, against 0.13 and 0.99
#: on those within 1 mm.
ARC_NEIGHBOUR_SLICES = 2
ARC_CENTRE_TOLERANCE = 0.3
ARC_RADIUS_RATIO = 1.1


def _arc_mismatch(stack: SliceStack, i: int, j: int, lv: LvFrame, arc: NDArray[np.bool_], ring: LvFrame) -> str:
    """Why slice ``i``'s open arc ``lv`` does not continue slice ``j``'s closed ``ring`` ('' when it does)."""
    a, b = stack.slices[i], stack.slices[j]
    pa, pb = float(np.mean(a.pixel_spacing)), float(np.mean(b.pixel_spacing))
    shift = float(np.linalg.norm(slice_to_slice(a, b, lv.centre) - ring.centre)) * pb
    r_ring = float(np.mean(ring.endo)) * pb
    r_arc = float(np.mean(lv.endo[arc])) * pa
    if shift > ARC_CENTRE_TOLERANCE * r_ring:
        return f"its centre {shift:.0f} mm off the next closed ring's"
    if r_arc > ARC_RADIUS_RATIO * r_ring:
        return f"its radius {r_arc:.0f} mm against the next closed ring's {r_ring:.0f}"
    return ""


def _check_arcs(works: list[tuple[_SliceWork | None, str]], stack: SliceStack, ed: int) -> None:
    """Drop, in place, the open basal arcs that do not continue a closed ring next to them
    (:data:`ARC_NEIGHBOUR_SLICES`), and the slices found from the long axis's point whose
    end-diastolic ring does not; a slice whose end-diastolic arc is dropped is skipped."""
    def closed(j: int, f: int) -> LvFrame | None:
        w = works[j][0]
        ok = w is not None and not w.from_line and w.lv[f] is not None and w.arcs[f] is None
        return w.lv[f] if ok else None

    drops: dict[int, dict[int, str]] = {}
    for i, (w, _) in enumerate(works):
        if w is None:
            continue
        for f, arc in enumerate(w.arcs):
            if w.lv[f] is None or (arc is None and not (w.from_line and f == ed)):
                continue
            if arc is None:
                arc = np.ones(len(w.lv[f].endo), bool)
            near = sorted((j for j in range(len(works)) if 0 < abs(j - i) <= ARC_NEIGHBOUR_SLICES),
                          key=lambda j: abs(j - i))
            ring = next(((j, r) for j in near if (r := closed(j, f)) is not None), None)
            why = ("no closed ring within two slices" if ring is None
                   else _arc_mismatch(stack, i, ring[0], w.lv[f], arc, ring[1]))
            if why:
                drops.setdefault(i, {})[f] = why
    for i, frames in drops.items():
        w = works[i][0]
        if ed in frames:
            works[i] = (None, f"myocardial ring open in end-diastole and not the LV's: {frames[ed]}")
            continue
        for f, why in frames.items():
            w.lv[f], w.arcs[f] = None, None
            w.rv_masks[f] = None
            w.notes[f] = f"myocardial ring open and not the LV's: {why}"


def _drop_grey_cavities(works: list[tuple[_SliceWork | None, str]], ed: int, opts: SegmentOptions) -> None:
    """Skip, in place, the slices whose end-diastolic cavity is far greyer than the stack's.

    Beyond the apex a thick slice still holds the tip of the cavity, partial-volumed to a
    grey dot ringed by the apical wall; the plane itself cuts no cavity. The LV's own
    slices share one blood-to-myocardium contrast (each slice is normalized alike), so a
    slice below ``min_slice_contrast`` of the median contrast is such a tip.
    """
    contrast = {i: w.lv[ed].blood - w.lv[ed].myo for i, (w, _) in enumerate(works)
                if w is not None and w.lv[ed] is not None}
    if len(contrast) < 3:
        return
    typical = float(np.median(list(contrast.values())))
    for i, c in contrast.items():
        if c < opts.min_slice_contrast * typical:
            works[i] = (None, f"end-diastolic cavity {c / typical:.0%} as bright as the stack's: "
                              "the cavity's tip beyond the apex (partial volume)")


def _keep_run_through_ed(lvs: list[LvFrame | None], notes: list[str], ed: int, periodic: bool,
                         max_gap: int = 1) -> None:
    """Drop, in place, the frames not joined to end-diastole by found frames (``max_gap`` missing
    frames at a time allowed; across the cycle's end when ``periodic``).

    A basal slice sees the LV from end-diastole until the valve plane descends through it in
    systole, then the atrium, whose wall is as dark as myocardium: a cavity that comes back
    after the LV was lost for longer than that is the atrium, not the ventricle. Past a missing
    frame the run goes on only through two found frames in a row: a lone frame between misses
    is the valve plane's edge passing (the real study's basal slice, whose ring held again in
    the frame after it broke, and broke for good in the next).
    """
    n = len(lvs)
    keep = [False] * n
    keep[ed] = lvs[ed] is not None

    def found(f: int) -> bool:
        if not periodic and not 0 <= f < n:
            return False
        return lvs[f % n] is not None

    for step in (1, -1):
        f, gap = ed, 0
        for _ in range(n - 1):
            f += step
            if not periodic and not 0 <= f < n:
                break
            f %= n
            if f == ed:
                break
            if lvs[f] is None or (gap and not found(f + step)):
                gap += 1
                if gap > max_gap:
                    break
                continue
            gap = 0
            keep[f] = True
    for f in range(n):
        if lvs[f] is not None and not keep[f]:
            lvs[f] = None
            notes[f] = "cavity found again after the LV was lost for several frames: the atrium"


def _same_area(radii: NDArray[np.float64], like: NDArray[np.float64]) -> NDArray[np.float64]:
    """``radii`` (a star-shaped contour on equal angles) scaled to enclose the area of ``like``."""
    return radii * np.sqrt(np.sum(like**2) / max(float(np.sum(radii**2)), 1e-12))


def _smooth_lv(lvs: list[LvFrame | None], weights: NDArray[np.float64] | None) -> None:
    """Smooth centres and radii over the cycle (weights of :func:`time_weights`), in place.

    The shape is smoothed, not the size: each frame's endo- and epicardium are scaled back to
    the areas they enclosed before. (An average over time raises the cavity's end-systolic
    minimum and lowers its end-diastolic maximum, which biases the ejection fraction low.)
    """
    if weights is None:
        return
    cs = _smooth_over_time([None if lv is None else lv.centre for lv in lvs], weights)
    en = _smooth_over_time([None if lv is None else lv.endo for lv in lvs], weights)
    ep = _smooth_over_time([None if lv is None else lv.epi for lv in lvs], weights)
    for i, lv in enumerate(lvs):
        if lv is None:
            continue
        endo, epi = _same_area(en[i], lv.endo), _same_area(ep[i], lv.epi)
        lv.centre, lv.endo, lv.epi = cs[i], endo, np.maximum(epi, endo + 1.0)


def _smooth_masks(masks: list[NDArray[np.uint8] | None], weights: NDArray[np.float64] | None) -> list:
    """Masks smoothed over the cycle through their signed distances, each keeping its pixel count."""
    if weights is None:
        return masks
    sd = _smooth_over_time([None if m is None else _signed_distance(m) for m in masks], weights)
    out: list[NDArray[np.uint8] | None] = []
    for m, d in zip(masks, sd):
        if d is None:
            out.append(None)
            continue
        n = int(m.sum())
        level = np.partition(d.ravel(), d.size - n)[d.size - n] if 0 < n < d.size else 0.0
        out.append((d >= level).astype(np.uint8) if n else (d > 0).astype(np.uint8))
    return out


def frame_contours(
    lv: LvFrame | None,
    rv_mask: NDArray[np.uint8] | None,
    angles: NDArray[np.float64],
    shape: tuple[int, int],
    *,
    px_mm: float,
    opts: SegmentOptions,
    image: NDArray[np.float32] | None = None,
    arc: NDArray[np.bool_] | None = None,
    endo_only: bool = False,
) -> tuple[dict[str, NDArray[np.float64]], NDArray[np.uint8], str]:
    """Contours and the label map of one frame from its LV radii and RV mask.

    With ``image`` (the smoothed, normalized frame) the RV free wall is placed
    on the blood-to-wall edge of the contour convention. ``endo_only`` (a basal slice
    whose ring the valve plane opens): the LV endocardium alone, an open arc over the
    rays ``arc`` (:func:`wall_arc`) when given and not all of them, and the cavity
    labelled up to the chord between its ends. The epicardium there is not drawn: the
    plane cuts the base's wall obliquely, and the edge found inside it was measured
    7 mm off on the tune seeds.
    """
    labels = np.zeros(shape, np.uint8)
    out: dict[str, NDArray[np.float64]] = {}
    if lv is None:
        return out, labels, ""
    if endo_only:
        if arc is not None and not arc.all():
            order = arc_order(arc)
            pts = polar_to_points(lv.centre, angles[order], lv.endo[order])
            out["lv_endocardium"] = resample_open(pts)
        else:
            pts = polar_to_points(lv.centre, angles, lv.endo)
            out["lv_endocardium"] = resample_closed(pts)
        labels[fill_polygon(shape, pts) > 0] = LABEL_LV
        return out, labels, ""
    endo_pts = polar_to_points(lv.centre, angles, lv.endo)
    epi = lv.epi.copy()
    epi_pts = polar_to_points(lv.centre, angles, epi)
    note = ""
    rv = None
    if rv_mask is not None and rv_mask.sum() > 0:
        reach = max(2.0, opts.rv_gap_mm / px_mm)
        level = None
        if image is not None:
            # the RV's own blood level (its coil sensitivity and inflow differ from the LV's)
            core = cv2.erode(rv_mask, np.ones((3, 3), np.uint8))
            vals = image[(core if core.any() else rv_mask) > 0]
            blood = min(float(np.median(vals)), lv.blood) if vals.size else lv.blood
            kappa = 0.5 if opts.contour_convention == "edge" else opts.endo_level
            level = lv.myo + kappa * max(blood - lv.myo, 0.0)
        rv = split_outline(rv_mask, lv.centre, epi, angles, epi_pts, reach, opts, image=image, level=level)
        if rv is None:
            note = "RV outline does not meet the septum"
        else:
            # the septum's RV side is the LV epicardium there: one curve for both
            r_sept = points_to_polar(np.vstack([rv.septum, polar_to_points(lv.centre, angles[~rv.septal_rays],
                                                                             epi[~rv.septal_rays])]),
                                     lv.centre, angles)
            # (only where they are already close: across a wider gap the septum's RV side and
            # the LV epicardium are different edges, and the gap is septal tissue of neither)
            min_r = lv.endo + opts.min_wall_mm / px_mm
            close = rv.septal_rays & (np.abs(r_sept - epi) <= opts.septum_contact_mm / px_mm)
            epi = np.where(close, np.maximum(r_sept, min_r), epi)
            epi_pts = polar_to_points(lv.centre, angles, epi)
    else:
        note = "no RV found"
    epi_mask = fill_polygon(shape, epi_pts)
    out["lv_endocardium"] = resample_closed(endo_pts)
    out["lv_epicardium"] = resample_closed(epi_pts)
    out["lv_epicardium_free"] = resample_open(np.vstack([epi_pts, epi_pts[:1]]))
    if rv is not None:
        out["rv_freewall"] = resample_open(rv.freewall)
        out["rv_septum"] = resample_open(rv.septum)
        out["rv_endocardium"] = resample_closed(np.vstack([rv.freewall, rv.septum[1:-1]]))
        out["rv_inserts"] = rv.inserts.copy()
        labels[fill_polygon(shape, out["rv_endocardium"]) > 0] = LABEL_RV
        free = polar_to_points(lv.centre, angles[rv.free_arc], epi[rv.free_arc])
        free[0], free[-1] = rv.inserts[0], rv.inserts[1]
        out["lv_epicardium_free"] = resample_open(free)
    labels[epi_mask > 0] = LABEL_MYO
    labels[fill_polygon(shape, endo_pts) > 0] = LABEL_LV
    return out, labels, note


# --------------------------------------------------------------------------- public API


def segment_stack(
    stack: SliceStack,
    *,
    options: SegmentOptions | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Segmentation:
    """Segment LV cavity, LV myocardium and RV cavity in every slice and frame.

    Parameters
    ----------
    stack : SliceStack
        Short-axis cine slices (base to apex).
    options : SegmentOptions, optional
        Method parameters (defaults suit cine bSSFP).
    progress : callable, optional
        Called as ``progress(done, total)`` after each slice.

    Returns
    -------
    Segmentation
        Per slice: status, ACDC label maps (F, rows, cols), contours per frame.

    Raises
    ------
    InputError
        When fewer than ``options.min_slices`` slices could be segmented; the
        message names the skipped slices and why.
    """
    opts = options or SegmentOptions()
    if not isinstance(stack, SliceStack):
        raise TypeError(f"stack must be a SliceStack, got {type(stack).__name__}")
    ed = opts.ed_frame if opts.ed_frame is not None else (stack.ed_frame or 0)
    if not 0 <= ed < stack.n_frames:
        raise InputError(f"end-diastolic frame {ed} is outside 0..{stack.n_frames - 1}")
    normalized = [np.asarray(s.images, np.float32) / np.float32(robust_scale(s.images)) for s in stack.slices]
    axis = locate_long_axis(
        stack, normalized, ed_frame=ed, roi_mm=opts.roi_mm, min_radius_mm=opts.min_lv_radius_mm,
        max_radius_mm=opts.max_lv_radius_mm, line_tolerance_mm=opts.line_tolerance_mm,
        rv_direction_lps=opts.rv_direction_lps,
    )
    angles = np.arange(opts.n_angles) * (2 * np.pi / opts.n_angles)
    results: list[SliceSegmentation] = []
    works: list[tuple[_SliceWork | None, str]] = []
    for i in range(len(stack)):
        if progress is not None and i > 0:
            progress(i, len(stack))
        sl = stack.slices[i]
        if not axis.found[i]:
            works.append((None, "no LV blood pool on the long axis"))
            continue
        works.append(_segment_slice(sl, normalized[i], axis.centres[i], axis.radii[i], ed, opts))
    found = [j for j in range(len(stack)) if axis.found[j] and works[j][0] is not None]
    for i, sl in enumerate(stack.slices):
        # no blob near the line (a basal pool merged with the outflow tract or an atrium, a small
        # apical one): try the line's point, with the nearest found slice's radius
        if axis.found[i] or not found:
            continue
        j = min(found, key=lambda j: abs(j - i))
        r = axis.radii[j] * float(np.mean(stack.slices[j].pixel_spacing)) / float(np.mean(sl.pixel_spacing))
        work, _ = _segment_slice(sl, normalized[i], axis.centres[i], r, ed, opts)
        if work is not None:
            work.from_line = True
            works[i] = (work, "")
    _drop_grey_cavities(works, ed, opts)
    _check_arcs(works, stack, ed)
    for sl, (work, reason) in zip(stack.slices, works):
        shape = sl.shape
        empty = np.zeros((sl.n_frames,) + shape, np.uint8)
        if work is None:
            results.append(SliceSegmentation(sl.slice_id, "skipped", reason, empty,
                                             [{} for _ in range(sl.n_frames)], [""] * sl.n_frames))
            continue
        px = float(np.mean(sl.pixel_spacing))
        contours, labels, notes = [], empty, list(work.notes)
        for f in range(sl.n_frames):
            c, lab, note = frame_contours(work.lv[f], work.rv_masks[f], angles, shape, px_mm=px, opts=opts,
                                          image=work.smoothed[f], arc=work.arcs[f],
                                          endo_only=work.arcs[ed] is not None or work.arcs[f] is not None)
            contours.append(c)
            labels[f] = lab
            if note and not notes[f]:
                notes[f] = note
        open_lv = [a is not None and not a.all() and bool(c) for a, c in zip(work.arcs, contours)]
        results.append(SliceSegmentation(sl.slice_id, "ok", "", labels, contours, notes,
                                         open_lv if any(open_lv) else []))
    if progress is not None:
        progress(len(stack), len(stack))
    _check_enough(stack, results, opts.min_slices)
    return Segmentation(stack, results, "opencv")


def segment_long_axis(
    views: Sequence[Slice],
    segmentation: Segmentation,
    *,
    options: SegmentOptions | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[SliceSegmentation]:
    """Segment long-axis cine views guided by a short-axis segmentation.

    Each view's frame ``f`` is segmented from where the short-axis contours of
    frame ``f`` cross it (:mod:`heartsteer.imaging.segment.lax`): the LV
    endocardium and epicardium as open curves round the apex, their walls followed
    above the most basal short-axis ring to the valves' annulus (``lax_base_reach_mm``),
    and the RV septum and free wall, up to the most basal RV ring, where the
    short-axis RV crosses the view on two levels or more.

    Parameters
    ----------
    views : sequence of Slice
        Long-axis slices with the short-axis stack's frame count.
    segmentation : Segmentation
        The short-axis result (:func:`segment_stack`).

    Returns
    -------
    list of SliceSegmentation
        One per view, in the order given; a view that no short-axis ring crosses in
        any frame is ``"skipped"`` with the reason. Contours are pixel curves of
        the view (kinds ``lv_endocardium``, ``lv_epicardium``, ``lv_epicardium_free``,
        ``rv_endocardium``, ``rv_freewall``, ``rv_septum``), all open.
    """
    opts = options or SegmentOptions()
    stack = segmentation.stack
    kinds = ("lv_endocardium", "lv_epicardium", "rv_endocardium")
    out: list[SliceSegmentation] = []
    for i, view in enumerate(views):
        if progress is not None:
            progress(i, len(views))
        n_f = view.n_frames
        labels = np.zeros((n_f,) + view.shape, np.uint8)
        if n_f != stack.n_frames:
            out.append(SliceSegmentation(view.slice_id, "skipped",
                                         f"{n_f} frames where the short-axis stack has {stack.n_frames}",
                                         labels, [{} for _ in range(n_f)], [""] * n_f))
            continue
        image = np.asarray(view.images, np.float32) / np.float32(robust_scale(view.images))
        px = float(np.mean(view.pixel_spacing))
        contours, notes = [], []
        for f in range(n_f):
            rings = [{k: segmentation.contour(s.slice_id, f, k, space="patient") for k in kinds}
                     for s in segmentation.slices if s.ok and not s.lv_open(f)]
            rings = [{k: v for k, v in r.items() if v is not None} for r in rings]
            c, note = segment_lax_frame(image[f], Crossings.from_rings(view, rings), px_mm=px, opts=opts)
            contours.append(c)
            notes.append(note)
            labels[f] = _lax_labels(view.shape, c)
        if not any(contours):
            # the reason says it once (not again for every frame)
            reasons = sorted({n for n in notes if n})
            out.append(SliceSegmentation(view.slice_id, "skipped", "; ".join(reasons) or "no contours", labels,
                                         contours, [""] * n_f))
        else:
            out.append(SliceSegmentation(view.slice_id, "ok", "", labels, contours, notes))
    if progress is not None:
        progress(len(views), len(views))
    return out


def _lax_labels(shape: tuple[int, int], c: dict) -> NDArray[np.uint8]:
    """ACDC labels of a long-axis frame: the cavities closed by their basal cut, the LV wall between."""
    lab = np.zeros(shape, np.uint8)
    if "lv_epicardium" in c:
        lab |= fill_polygon(shape, c["lv_epicardium"]) * np.uint8(LABEL_MYO)
    if "lv_endocardium" in c:
        lab[fill_polygon(shape, c["lv_endocardium"]) > 0] = LABEL_LV
    if "rv_endocardium" in c:
        lab[(fill_polygon(shape, c["rv_endocardium"]) > 0) & (lab == 0)] = LABEL_RV
    return lab


def lax_guide_point_records(views: Sequence[Slice], results: Sequence[SliceSegmentation]) -> list[SliceContour]:
    """The long-axis contours as biv-me records (``LAX_`` types, patient mm), by frame, then view."""
    n_f = max((len(r.contours) for r in results), default=0)
    return _records(list(zip(views, results)), n_f, [k for k in GP_CONTOUR_TYPES if k != "rv_inserts"], "LAX_")


def _check_enough(stack: SliceStack, results: Sequence[SliceSegmentation], min_slices: int) -> None:
    ok = [r for r in results if r.ok]
    if len(ok) < min_slices:
        bad = "; ".join(f"slice {r.slice_id}: {r.reason}" for r in results if not r.ok) or "none skipped"
        raise InputError(
            f"patient {stack.patient_id}: only {len(ok)} of {len(results)} slices could be segmented "
            f"(at least {min_slices} needed); skipped {bad}"
        )


def segmentation_from_labels(
    stack: SliceStack,
    labels: Sequence[ArrayLike],
    *,
    options: SegmentOptions | None = None,
) -> Segmentation:
    """Contours from given ACDC label maps (``--method labels``).

    Parameters
    ----------
    stack : SliceStack
    labels : sequence of array_like, one per slice, shape (F, rows, cols)
        0 background, 1 RV cavity, 2 LV myocardium, 3 LV cavity; a frame
        without labels (all zero) gets no contours.
    options : SegmentOptions, optional
        Only the RV/septum split parameters and ``min_slices`` are used.
    """
    opts = options or SegmentOptions()
    if len(labels) != len(stack):
        raise InputError(f"{len(labels)} label volumes for {len(stack)} slices")
    angles = np.arange(opts.n_angles) * (2 * np.pi / opts.n_angles)
    results = []
    for sl, lab in zip(stack.slices, labels):
        lab = np.asarray(lab)
        if lab.shape != (sl.n_frames,) + sl.shape:
            raise InputError(f"slice {sl.slice_id}: labels have shape {lab.shape}, "
                             f"expected {(sl.n_frames,) + sl.shape}")
        if not np.isin(lab, [0, 1, 2, 3]).all():
            raise InputError(f"slice {sl.slice_id}: labels must be 0, 1, 2 or 3 (ACDC codes)")
        px = float(np.mean(sl.pixel_spacing))
        contours, notes = [], []
        for f in range(sl.n_frames):
            lv = _lv_from_labels(lab[f], angles)
            rv = (lab[f] == LABEL_RV).astype(np.uint8) if lv is not None and (lab[f] == LABEL_RV).any() else None
            c, _, note = frame_contours(lv, rv, angles, sl.shape, px_mm=px, opts=opts)
            contours.append(c)
            notes.append(note if lv is not None else "no LV labels")
        status = "ok" if any(contours) else "skipped"
        results.append(SliceSegmentation(sl.slice_id, status, "" if status == "ok" else "no LV labels in any frame",
                                         lab.astype(np.uint8), contours, notes))
    _check_enough(stack, results, opts.min_slices)
    return Segmentation(stack, results, "labels")


def _lv_from_labels(lab: NDArray, angles) -> LvFrame | None:
    cav = lab == LABEL_LV
    epi = (lab == LABEL_LV) | (lab == LABEL_MYO)
    if cav.sum() == 0 or epi.sum() == 0:
        return None
    epi = ndimage.binary_fill_holes(epi)
    o_endo = mask_outline(cav)
    o_epi = mask_outline(epi)
    if o_endo is None or o_epi is None:
        return None
    centre = o_endo.mean(axis=0)
    endo = points_to_polar(o_endo, centre, angles)
    epi_r = np.maximum(points_to_polar(o_epi, centre, angles), endo + 0.5)
    return LvFrame(centre, endo, epi_r, 1.0, 0.0, np.ones(len(angles), bool), float(cav.sum()))


# --------------------------------------------------------------------------- guide points


def guide_point_records(segmentation: Segmentation) -> list[SliceContour]:
    """The contours of a segmentation as biv-me guide-point records (patient mm).

    Kinds map to biv-me types by :data:`GP_CONTOUR_TYPES`; the LV epicardium
    written is the part off the septum (``lv_epicardium_free``), the septum
    being given by ``SAX_RV_SEPTUM``, as biv-me does.

    Returns
    -------
    list of SliceContour
        Ordered by frame, then slice, then contour type.
    """
    return _records([(segmentation.stack.by_id(s.slice_id), s) for s in segmentation.slices],
                    segmentation.stack.n_frames, list(GP_CONTOUR_TYPES), "SAX_")


def _records(views, n_frames: int, kinds, prefix: str) -> list[SliceContour]:
    """Guide-point records of ``(Slice, SliceSegmentation)`` pairs by frame, then slice, then kind;
    the biv-me type of a kind is :data:`GP_CONTOUR_TYPES`'s with ``prefix`` for its ``SAX_``."""
    out: list[SliceContour] = []
    for f in range(n_frames):
        for sl, res in views:
            d = res.contours[f] if f < len(res.contours) else {}
            for kind in kinds:
                pts = d.get(kind)
                if pts is None or len(pts) == 0:
                    continue
                gp = GP_CONTOUR_TYPES[kind].replace("SAX_", prefix)
                out.append(SliceContour(f, res.slice_id, gp, sl.pixel_to_patient(pts)))
    return out


#: biv-me contour types read back by :func:`segmentation_from_guidepoints`.
_GP_TO_KIND = {v: k for k, v in GP_CONTOUR_TYPES.items()}


def segmentation_from_guidepoints(
    stack: SliceStack, records: Iterable[SliceContour], *, min_slices: int = 1
) -> Segmentation:
    """A segmentation made of given biv-me contours (``--method guidepoints``).

    The contours of the stack's slices are projected to pixel coordinates;
    label maps are drawn from them: LV cavity inside SAX_LV_ENDOCARDIAL,
    myocardium inside the epicardium (SAX_LV_EPICARDIAL closed by
    SAX_RV_SEPTUM where biv-me leaves the septum out), RV cavity inside
    SAX_RV_FREEWALL + SAX_RV_SEPTUM. Records of other slices (long axis) are
    ignored here.
    """
    ids = {s.slice_id for s in stack.slices}
    per: dict[tuple[int, int], dict[str, list[NDArray[np.float64]]]] = {}
    for r in records:
        if r.slice_id not in ids or r.kind not in _GP_TO_KIND or not 0 <= r.frame < stack.n_frames:
            continue
        sl = stack.by_id(r.slice_id)
        kinds = per.setdefault((r.slice_id, r.frame), {})
        kinds.setdefault(_GP_TO_KIND[r.kind], []).append(sl.patient_to_pixel(r.points))
    results = []
    for sl in stack.slices:
        labels = np.zeros((sl.n_frames,) + sl.shape, np.uint8)
        contours: list[dict[str, NDArray[np.float64]]] = []
        notes = []
        for f in range(sl.n_frames):
            d = {k: np.vstack(v) for k, v in per.get((sl.slice_id, f), {}).items()}
            c = dict(d)
            if "lv_endocardium" in d:
                c["lv_endocardium"] = d["lv_endocardium"]
            if "rv_freewall" in d:
                rv = np.vstack([d["rv_freewall"], d.get("rv_septum", np.zeros((0, 2)))])
                c["rv_endocardium"] = rv
                labels[f][fill_polygon(sl.shape, rv) > 0] = LABEL_RV
            if "lv_epicardium_free" in d:
                epi = d["lv_epicardium_free"]
                if "rv_septum" in d:
                    epi = _close_with(epi, d["rv_septum"])
                c["lv_epicardium"] = epi
                labels[f][fill_polygon(sl.shape, epi) > 0] = LABEL_MYO
            if "lv_endocardium" in d:
                labels[f][fill_polygon(sl.shape, d["lv_endocardium"]) > 0] = LABEL_LV
            contours.append(c)
            notes.append("" if c else "no contours")
        status = "ok" if any(contours) else "skipped"
        results.append(SliceSegmentation(sl.slice_id, status, "" if status == "ok" else "no guide points on this slice",
                                         labels, contours, notes))
    _check_enough(stack, results, min_slices)
    return Segmentation(stack, results, "guidepoints")


def _close_with(arc: NDArray[np.float64], other: NDArray[np.float64]) -> NDArray[np.float64]:
    """Join an open arc with another open arc into one closed polygon (the order that jumps least)."""
    fwd = np.linalg.norm(arc[-1] - other[0]) + np.linalg.norm(other[-1] - arc[0])
    rev = np.linalg.norm(arc[-1] - other[-1]) + np.linalg.norm(other[0] - arc[0])
    return np.vstack([arc, other if fwd <= rev else other[::-1]])


def reference_from_guidepoints(stack: SliceStack, records: Iterable[SliceContour]) -> dict:
    """biv-me short-axis guide points as reference contours for :mod:`heartsteer.imaging.metrics`.

    Returns ``{(slice_id, frame, kind): (n, 2) pixel points}`` with kinds
    ``lv_endocardium`` (SAX_LV_ENDOCARDIAL), ``lv_epicardium``
    (SAX_LV_EPICARDIAL, often open: biv-me leaves the septum to the RV
    septum contour) and ``rv_endocardium`` (SAX_RV_FREEWALL joined with
    SAX_RV_SEPTUM when both exist), for the slices of ``stack``.
    """
    ids = {s.slice_id for s in stack.slices}
    parts: dict[tuple[int, int], dict[str, list[NDArray[np.float64]]]] = {}
    for r in records:
        if r.slice_id in ids:
            parts.setdefault((r.slice_id, r.frame), {}).setdefault(r.kind, []).append(
                stack.by_id(r.slice_id).patient_to_pixel(r.points)
            )
    out = {}
    for (sid, f), d in parts.items():
        if "SAX_LV_ENDOCARDIAL" in d:
            out[(sid, f, "lv_endocardium")] = np.vstack(d["SAX_LV_ENDOCARDIAL"])
        if "SAX_LV_EPICARDIAL" in d:
            out[(sid, f, "lv_epicardium")] = np.vstack(d["SAX_LV_EPICARDIAL"])
        if "SAX_RV_FREEWALL" in d:
            fw = np.vstack(d["SAX_RV_FREEWALL"])
            out[(sid, f, "rv_endocardium")] = (
                join_open_arcs(fw, np.vstack(d["SAX_RV_SEPTUM"])) if "SAX_RV_SEPTUM" in d else fw
            )
    return out


def produced_contours(segmentation: Segmentation) -> tuple[dict, dict]:
    """Our closed contours and LV centres keyed like :func:`reference_from_guidepoints`."""
    produced, centres = {}, {}
    for sid, f, kind, pts in segmentation.iter_contours():
        if kind in ("lv_endocardium", "lv_epicardium", "rv_endocardium"):
            produced[(sid, f, kind)] = pts
        if kind == "lv_endocardium":
            centres[(sid, f)] = pts.mean(axis=0)
    return produced, centres
