"""Registration: the generic heart fitted to a patient's contours, and image targets (ARCHITECTURE §9).

* :func:`contour_set` sorts guide-point records into arcs per frame, slice and type
  (:class:`ContourSet`); :func:`contour_surfaces` gives the matching model surfaces
  (``lv_endo``, ``lv_epi``, ``rv_endo``, ``rv_epi``).
* :func:`patient_frame` finds the long axis, the RV direction and the base level.
* :func:`register_mesh` fits a similarity, then a smooth nonrigid warp, to the
  end-diastolic contours (:class:`FitResult` with the adapted :class:`~heartsteer.mesh.Mesh`);
  :func:`first_stable` backs the warp off (where the pilot fails, then everywhere) until
  the pilot's beat runs on it.
* :func:`cut_surface` / :func:`model_contours` intersect a surface with a slice plane;
  :func:`contour_distance` compares model and image contours in the plane.
* :func:`simulation_times` maps image frames to simulation time, :func:`phase_alignment`
  aligns them with the pilot's beat by LV cavity area landmarks; :func:`build_image_targets`
  derives the in-plane targets of the pilot's surface nodes for every frame and slice.
* :func:`register_options` validates the ``register:`` config section (:data:`REGISTER_SCHEMA`).

Lengths in mm (patient LPS coordinates), times in s.
"""

from heartsteer.registration.accuracy import contour_distances_over_time
from heartsteer.registration.compare import compare_frame, summarize_distances
from heartsteer.registration.contours import CONTOUR_TYPES, ContourSet, ImageContour, contour_set
from heartsteer.registration.fit import (
                                         LOCAL_RADIUS_MM,
                                         WARP_FRACTIONS,
                                         FitResult,
                                         Similarity,
                                         first_stable,
                                         rank_templates,
                                         register_mesh,
                                         smallest_volume_ratio,
                                         tet_quality,
                                         warp_directions,
)
from heartsteer.registration.frame import PatientFrame, patient_frame
from heartsteer.registration.options import REGISTER_SCHEMA, RegisterOptions, register_options
from heartsteer.registration.phase import PhaseAlignment, phase_alignment
from heartsteer.registration.slicing import (
                                         SlicePlane,
                                         SurfaceCut,
                                         as_plane,
                                         contour_distance,
                                         cut_surface,
                                         is_closed,
                                         model_contours,
)
from heartsteer.registration.surfaces import contour_surfaces
from heartsteer.registration.targets import ImageTargets, PilotSampler, build_image_targets, simulation_times

__all__ = [
    "rank_templates",
    "PhaseAlignment",
    "phase_alignment",
    "contour_distances_over_time",
    "CONTOUR_TYPES",
    "WARP_FRACTIONS",
    "LOCAL_RADIUS_MM",
    "REGISTER_SCHEMA",
    "ContourSet",
    "FitResult",
    "ImageContour",
    "ImageTargets",
    "PatientFrame",
    "PilotSampler",
    "RegisterOptions",
    "Similarity",
    "SlicePlane",
    "SurfaceCut",
    "as_plane",
    "compare_frame",
    "contour_distance",
    "contour_set",
    "contour_surfaces",
    "cut_surface",
    "first_stable",
    "smallest_volume_ratio",
    "build_image_targets",
    "is_closed",
    "model_contours",
    "patient_frame",
    "register_mesh",
    "register_options",
    "simulation_times",
    "summarize_distances",
    "tet_quality",
    "warp_directions",
]
