"""Basal slices that the valve plane cuts: open LV arcs (``segment.min_arc_fraction``).

On such a slice the myocardial ring is open toward the outflow tract or an atrium. Its LV
endocardium is drawn, alone, as an open arc over the rays where the wall runs unbroken, and
only where that arc continues the closed ring of a slice at most two away
(:func:`heartsteer.imaging.segment.pipeline._check_arcs`).
"""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.imaging import metrics
from heartsteer.imaging.metrics import directed_contour_distance
from heartsteer.imaging.segment import segment_stack
from heartsteer.imaging.segment.lv import LvFrame
from heartsteer.imaging.segment.pipeline import (
    ARC_CENTRE_TOLERANCE,
    ARC_GAP_RAYS,
    ARC_RADIUS_RATIO,
    LABEL_LV,
    SegmentOptions,
    _bridge_gap,
    _check_arcs,
    _SliceWork,
    arc_order,
    frame_contours,
    wall_arc,
)
from heartsteer.imaging.segment.polar import polar_to_points

from ._synthetic import circle, open_base_stack, ring_stack

N = 96
ANGLES = np.arange(N) * (2 * np.pi / N)


def _rays(*gaps: tuple[int, int]) -> np.ndarray:
    r = np.ones(N, bool)
    for a, b in gaps:
        r[np.arange(a, b) % N] = False
    return r


# ---------------------------------------------------------------- the arc's rays


def test_a_closed_ring_is_its_own_arc():
    assert wall_arc(np.ones(N, bool), 0.6).all()


def test_the_arc_is_the_rays_off_the_gap_and_runs_round_the_first_ray():
    arc = wall_arc(_rays((10, 30)), 0.6)
    assert arc.sum() == N - 20 and not arc[10:30].any()
    order = arc_order(arc)
    # one end to the other, through ray 0: consecutive round the circle
    assert order[0] == 30 and order[-1] == 9 and np.all(np.diff(order) % N == 1)


def test_small_holes_in_the_wall_are_bridged_and_larger_ones_split_it():
    small = _rays((10, 30), (60, 60 + ARC_GAP_RAYS))
    assert wall_arc(small, 0.6).sum() == N - 20
    # a hole one ray wider than the bridge splits the wall: the longer run is kept
    hole_end = 60 + ARC_GAP_RAYS + 1
    split = _rays((10, 30), (60, hole_end))
    assert wall_arc(split, 0.3).sum() == max(60 - 30, N - hole_end + 10)
    assert wall_arc(split, 0.6) is None     # neither run covers 60 % of the rays


def test_too_short_a_wall_gives_no_arc():
    assert wall_arc(_rays((0, 50)), 0.6) is None
    assert wall_arc(np.zeros(N, bool), 0.6) is None


def test_the_gap_is_bridged_linearly_and_the_arc_kept():
    arc = wall_arc(_rays((40, 60)), 0.6)
    endo = 10.0 + 0.05 * np.arange(N)
    lv = LvFrame(np.array([50.0, 50.0]), endo.copy(), endo + 6.0, 1.0, 0.25, np.ones(N, bool), 300.0)
    _bridge_gap(lv, arc)
    assert np.array_equal(lv.endo[arc], endo[arc])
    gap = np.arange(40, 60)
    t = (gap - 39) / 21.0
    assert np.allclose(lv.endo[gap], (1 - t) * endo[39] + t * endo[60])
    assert np.allclose(lv.epi - lv.endo, 6.0)


# ---------------------------------------------------------------- contours of an open slice


def test_an_open_slice_gives_its_endocardium_alone_as_an_open_arc():
    arc = wall_arc(_rays((0, 24)), 0.6)
    lv = LvFrame(np.array([48.0, 47.0]), np.full(N, 12.0), np.full(N, 19.0), 1.0, 0.25, np.ones(N, bool), 450.0)
    c, labels, _ = frame_contours(lv, None, ANGLES, (96, 96), px_mm=1.0, opts=SegmentOptions(), arc=arc,
                                  endo_only=True)
    assert sorted(c) == ["lv_endocardium"]
    pts = c["lv_endocardium"]
    assert np.allclose(np.hypot(*(pts - lv.centre).T), 12.0, atol=0.05)
    ends = polar_to_points(lv.centre, ANGLES[[24, 95]], np.full(2, 12.0))
    assert np.allclose(pts[[0, -1]], ends, atol=1e-6)          # from one end of the wall to the other
    assert set(np.unique(labels)) == {0, LABEL_LV}
    # the cavity is labelled up to the chord between the arc's ends
    assert (labels == LABEL_LV).sum() < np.pi * 12.0**2
    closed, _, _ = frame_contours(lv, None, ANGLES, (96, 96), px_mm=1.0, opts=SegmentOptions(), endo_only=True)
    assert sorted(closed) == ["lv_endocardium"]
    assert np.linalg.norm(closed["lv_endocardium"][0] - closed["lv_endocardium"][-1]) < 1.5


def test_an_open_contour_of_ours_is_measured_open():
    # the reference is the whole circle; ours three quarters of it: the missing quarter's
    # reference points are as far as the arc's ends, not as near as the chord between them
    ref = circle((50.0, 50.0), 15.0, 240)
    ours = circle((50.0, 50.0), 15.0, 240)[:180]
    res = metrics.compare_with_reference({(1, 0, "lv_endocardium"): ref}, {(1, 0, "lv_endocardium"): ours},
                                         spacing={1: (1.0, 1.0)}, centres={(1, 0): np.array([50.0, 50.0])})
    d_open = directed_contour_distance(ref, ours, b_closed=False, spacing=np.ones(2))
    d_closed = directed_contour_distance(ref, ours, b_closed=True, spacing=np.ones(2))
    assert d_open > d_closed + 0.5
    assert res[(1, 0, "lv_endocardium")]["ref_to_ours"] == pytest.approx(d_open)


# ---------------------------------------------------------------- the check against the neighbour


def _works(centre_shift: float = 0.0, radius: float = 14.0, ed_arc: bool = True, from_line: bool = False):
    """Four slices of ring_stack's geometry: slice 1 open (or, ``from_line``, closed but found from
    the long axis's point), the others closed rings of radius 14 px about one centre."""
    stack, _, _ = ring_stack(n_slices=4, n_frames=2, rv=False)
    c = np.array([52.0, 55.0])

    def lv(r, shift=0.0):
        return LvFrame(c + np.array([0.0, shift]), np.full(N, r), np.full(N, r + 6.0), 1.0, 0.25,
                       np.ones(N, bool), np.pi * r * r)

    arc = wall_arc(_rays((0, 20)), 0.6)
    works = [(_SliceWork([lv(radius, centre_shift * 14.0)] * 2, [None] * 2, [""] * 2, [None] * 2,
                         [arc if (ed_arc and not from_line) else None, None if from_line else arc],
                         from_line=from_line), "")]
    works += [(_SliceWork([lv(14.0)] * 2, [None] * 2, [""] * 2, [None] * 2, [None, None]), "") for _ in range(3)]
    return stack, works


def test_an_arc_that_continues_the_next_ring_is_kept():
    stack, works = _works(centre_shift=0.5 * ARC_CENTRE_TOLERANCE, radius=14.0 * 0.5 * (1 + ARC_RADIUS_RATIO))
    _check_arcs(works, stack, ed=0)
    w = works[0][0]
    assert w is not None and all(lv is not None for lv in w.lv) and all(a is not None for a in w.arcs)


@pytest.mark.parametrize("shift, radius, why", [
    (1.5 * ARC_CENTRE_TOLERANCE, 14.0, "centre"),
    (0.0, 14.0 * (ARC_RADIUS_RATIO + 0.05), "radius"),
])
def test_an_arc_off_the_next_ring_skips_its_slice(shift, radius, why):
    stack, works = _works(centre_shift=shift, radius=radius)
    _check_arcs(works, stack, ed=0)
    assert works[0][0] is None and why in works[0][1] and "not the LV's" in works[0][1]


def test_a_later_frames_arc_off_the_ring_is_dropped_alone():
    stack, works = _works(centre_shift=1.5 * ARC_CENTRE_TOLERANCE, ed_arc=False)
    _check_arcs(works, stack, ed=0)
    w = works[0][0]
    assert w.lv[0] is not None and w.lv[1] is None and "centre" in w.notes[1]


def test_an_arc_with_no_closed_ring_near_it_is_dropped():
    stack, works = _works()
    for k in (1, 2):
        works[k] = (None, "skipped")
    _check_arcs(works, stack, ed=0)
    assert works[0][0] is None and "no closed ring within two slices" in works[0][1]


def test_a_slice_found_from_the_long_axis_must_continue_a_ring_too():
    stack, works = _works(centre_shift=1.5 * ARC_CENTRE_TOLERANCE, from_line=True)
    _check_arcs(works, stack, ed=0)
    assert works[0][0] is None and "centre" in works[0][1]
    stack, works = _works(from_line=True)
    _check_arcs(works, stack, ed=0)
    assert works[0][0] is not None


# ---------------------------------------------------------------- whole stacks


@pytest.fixture(scope="module")
def open_base():
    # beyond the gap, grey tissue brighter than the myocardium (the valve leaflets' partial volume)
    stack, truth = open_base_stack(gap_level=0.6)
    return stack, truth, segment_stack(stack)


def test_the_open_basal_slice_gets_an_open_endocardium_on_the_cavity(open_base):
    stack, truth, seg = open_base
    s1 = seg.by_id(1)
    assert s1.status == "ok"
    for f in range(stack.n_frames):
        c = s1.contours[f]
        assert sorted(c) == ["lv_endocardium"] and s1.lv_open(f), (f, sorted(c), s1.frame_notes[f])
        t = truth[(1, f)]
        r = np.hypot(*(c["lv_endocardium"] - t["centre"]).T)
        assert np.abs(r - t["endo"]).max() < 0.6, f           # px
        # the arc spans the wall (80 degrees open): its ends lie across the gap
        gap = 2 * t["endo"] * np.sin(np.radians(40.0))
        assert np.linalg.norm(c["lv_endocardium"][0] - c["lv_endocardium"][-1]) == pytest.approx(gap, rel=0.1)
    # the closed slices below keep their rings
    assert all("lv_epicardium" in seg.by_id(2).contours[f] for f in range(stack.n_frames))


def test_an_open_basal_ring_off_the_stacks_axis_is_skipped():
    stack, _ = open_base_stack(gap_level=0.6, base_shift=0.5)
    seg = segment_stack(stack)
    s1 = seg.by_id(1)
    assert s1.status == "skipped" and "not the LV's" in s1.reason and "centre" in s1.reason


def test_a_ring_that_opens_only_in_systole_is_not_drawn_open():
    # the base leaving a slice in systole: those frames get no contours at all
    stack, truth = open_base_stack(gap_level=0.6, gap_frames=(3, 4, 5))
    seg = segment_stack(stack)
    s1 = seg.by_id(1)
    for f in range(stack.n_frames):
        if truth[(1, f)]["gap"]:
            assert not s1.contours[f], f
        else:
            assert "lv_epicardium" in s1.contours[f] and not s1.lv_open(f), f


def test_a_small_hole_at_the_first_ray_is_bridged_too():
    # the hole is the first ray without wall: the rays are read from the longest gap on
    arc = wall_arc(_rays((0, ARC_GAP_RAYS), (40, 60)), 0.6)
    assert arc.sum() == N - 20 and arc[0] and arc[ARC_GAP_RAYS - 1]
