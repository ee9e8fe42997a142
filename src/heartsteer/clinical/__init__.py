"""Clinical indices of a heart: volumes, EF, mass, AHA segments, wall thickness, strain, twist.

Arrays in, arrays and dicts out (ARCHITECTURE §12); no file I/O. Units mm, s, g, mL.

* :func:`heart_parts`: the surfaces and wall regions of a labelled, layered heart mesh
* :func:`cavity_volumes_ml`, :func:`wall_mass_g`: volumes and masses
* :func:`disc_volumes_ml`: summation of discs over image contours
* :func:`choose_ed_es`, :func:`volume_indices`: EDV, ESV, SV, EF, peak rates
* :func:`lv_frame`, :func:`aha_segments`: the AHA 17-segment model
* :func:`wall_thickness`, :func:`strain_field`, :func:`twist_deg`
* :func:`model_indices`, :func:`image_indices`, :func:`clinical_indices`: the §12 block; :func:`indices_row`
"""

from heartsteer.clinical.aha import AHA_NAMES, LVFrame, aha_segments, lv_frame, open_rim_nodes
from heartsteer.clinical.discs import close_arcs, disc_volumes_ml, loop_area
from heartsteer.clinical.indices import choose_ed_es, volume_indices
from heartsteer.clinical.strain import (
                                        COMPONENTS,
                                        deformation_gradients,
                                        green_lagrange,
                                        local_directions,
                                        resolved_strain,
                                        ring_rotation_deg,
                                        segment_means,
                                        tets_to_nodes,
                                        twist_deg,
)
from heartsteer.clinical.summary import (
                                        CONVENTIONS,
                                        INDEX_KEYS,
                                        StrainField,
                                        clinical_indices,
                                        image_indices,
                                        indices_row,
                                        model_indices,
                                        strain_field,
)
from heartsteer.clinical.thickness import surface_samples, wall_thickness
from heartsteer.clinical.volumes import (
                                        MYOCARDIAL_DENSITY_G_PER_ML,
                                        HeartParts,
                                        cavity_volumes_ml,
                                        heart_parts,
                                        tet_volumes,
                                        wall_mass_g,
)

__all__ = [
    "AHA_NAMES", "COMPONENTS", "CONVENTIONS", "INDEX_KEYS", "MYOCARDIAL_DENSITY_G_PER_ML", "HeartParts", "LVFrame",
    "StrainField", "aha_segments", "cavity_volumes_ml", "choose_ed_es", "clinical_indices", "close_arcs",
    "deformation_gradients", "disc_volumes_ml", "green_lagrange", "heart_parts", "image_indices", "indices_row",
    "local_directions", "loop_area", "lv_frame", "model_indices", "open_rim_nodes", "resolved_strain",
    "ring_rotation_deg", "segment_means", "strain_field", "surface_samples", "tet_volumes", "tets_to_nodes",
    "twist_deg", "volume_indices", "wall_mass_g", "wall_thickness",
]
