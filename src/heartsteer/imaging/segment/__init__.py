"""Segment the ventricles of a cine MRI study with OpenCV (ARCHITECTURE §1, §5).

The public API: :func:`segment_stack` (short axis), :func:`segment_long_axis` (long-axis
views guided by it), the given-contour readers (:func:`segmentation_from_labels`,
:func:`segmentation_from_guidepoints`) and the guide-point writers. The method is
described in :mod:`heartsteer.imaging.segment.pipeline`.

Modules, each importing only those listed before it (and :mod:`heartsteer.imaging.contours`,
:mod:`~heartsteer.imaging.metrics`, :mod:`~heartsteer.imaging.stack`):

- :mod:`~heartsteer.imaging.segment.polar`: sampling, dynamic programming and smoothing on rays
  about a centre;
- :mod:`~heartsteer.imaging.segment.masks`: the pixels inside a polygon, and a mask's outline;
- :mod:`~heartsteer.imaging.segment.locate`: the heart's place and the LV long axis;
- :mod:`~heartsteer.imaging.segment.rv`: the RV cavity and its split into free wall and septum;
- :mod:`~heartsteer.imaging.segment.lv`: the LV blood pool, endocardium and epicardium of a frame;
- :mod:`~heartsteer.imaging.segment.lax`: one long-axis frame from the short-axis crossings;
- :mod:`~heartsteer.imaging.segment.pipeline`: options, results, the per-slice and per-stack
  driver, label maps and guide points.
"""

from heartsteer.imaging.contours import resample_closed, resample_open
from heartsteer.imaging.segment.masks import mask_outline
from heartsteer.imaging.segment.pipeline import (
    CLOSED_KINDS,
    CONTOUR_KINDS,
    GP_CONTOUR_TYPES,
    LABEL_LV,
    LABEL_MYO,
    LABEL_RV,
    RECENTRE_ROUNDS,
    RECENTRE_TOLERANCE_PX,
    SEGMENT_SCHEMA,
    Segmentation,
    SegmentOptions,
    SliceSegmentation,
    frame_contours,
    guide_point_records,
    lax_guide_point_records,
    produced_contours,
    reference_from_guidepoints,
    segment_long_axis,
    segment_stack,
    segmentation_from_guidepoints,
    segmentation_from_labels,
    time_weights,
)

__all__ = [
    "CLOSED_KINDS",
    "CONTOUR_KINDS",
    "GP_CONTOUR_TYPES",
    "LABEL_LV",
    "LABEL_MYO",
    "LABEL_RV",
    "RECENTRE_ROUNDS",
    "RECENTRE_TOLERANCE_PX",
    "SEGMENT_SCHEMA",
    "SegmentOptions",
    "Segmentation",
    "SliceSegmentation",
    "frame_contours",
    "guide_point_records",
    "lax_guide_point_records",
    "mask_outline",
    "produced_contours",
    "reference_from_guidepoints",
    "resample_closed",
    "resample_open",
    "segment_long_axis",
    "segment_stack",
    "segmentation_from_guidepoints",
    "segmentation_from_labels",
    "time_weights",
]
