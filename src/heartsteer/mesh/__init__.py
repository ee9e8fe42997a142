"""Meshes of deformable objects: generators, springs, masses and surfaces.

Generators return a :class:`Mesh` (geometry and topology, before material is
assigned). Lengths are in mm, masses in g.

* :func:`thin_shell`, :func:`skirt` (with :class:`WalkingMotion`), :func:`generic_heart`
* :func:`springs_from_cells`, :func:`lumped_masses` for any triangle or tetrahedral mesh
* :func:`heart_surfaces`, :func:`boundary_faces`, :func:`cavity_volume`

Files are read by :mod:`heartsteer.io.meshfile`.
"""

from heartsteer.mesh._mesh import Kinematics, Mesh, NodeLabel, SpringKind
from heartsteer.mesh.heart import generic_heart
from heartsteer.mesh.masses import MYOCARDIUM_DENSITY, cell_measures, lumped_masses
from heartsteer.mesh.shell import grid_triangles, thin_shell
from heartsteer.mesh.skirt import WalkingMotion, skirt
from heartsteer.mesh.springs import skip_pairs, springs_from_cells, unique_edges
from heartsteer.mesh.surfaces import boundary_faces, cavity_volume, heart_surfaces

__all__ = [
    "MYOCARDIUM_DENSITY",
    "Kinematics",
    "Mesh",
    "NodeLabel",
    "SpringKind",
    "WalkingMotion",
    "boundary_faces",
    "cavity_volume",
    "cell_measures",
    "generic_heart",
    "grid_triangles",
    "heart_surfaces",
    "lumped_masses",
    "skip_pairs",
    "skirt",
    "springs_from_cells",
    "thin_shell",
    "unique_edges",
]
