"""Tiny models built in code for the physics tests."""

from __future__ import annotations

import numpy as np

from heartsteer.dynamics import build_model
from heartsteer.mesh._mesh import Mesh


def two_masses(*, k=1000.0, m1=1.0, m2=1.0, zeta=0.0, length=10.0):
    mesh = Mesh(points=np.array([[0.0, 0.0, 0.0], [length, 0.0, 0.0]]),
                cells=np.zeros((0, 3), np.int64), springs=np.array([[0, 1]]),
                spring_kind=np.zeros(1, np.int8), name="two_masses")
    return build_model(mesh, density=1.0, mass=[m1, m2], stiffness={0: k}, damping_ratio=zeta)


def tetra_cluster(*, k=800.0, zeta=0.05, gravity=(0.0, 0.0, 0.0), bulk_modulus=0.0):
    """Five nodes, ten springs: a small, genuinely 3-D nonlinear network (two tetrahedra,
    which carry a volume term when ``bulk_modulus`` > 0)."""
    pts = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10], [8, 8, 8]], float)
    springs = np.array([[i, j] for i in range(5) for j in range(i + 1, 5)])
    mesh = Mesh(points=pts, cells=np.array([[0, 1, 2, 3], [1, 2, 3, 4]]), springs=springs,
                spring_kind=np.zeros(len(springs), np.int8), name="cluster")
    return build_model(mesh, density=1.0, mass=[1.0, 0.7, 1.3, 0.9, 1.1], stiffness={0: k},
                       damping_ratio=zeta, gravity=gravity, bulk_modulus=bulk_modulus)


def hard_beat(gain: float, **overrides) -> tuple[float, float, object]:
    """(smallest tetrahedron volume ratio over a beat, LV ejection fraction, scene) of the
    generic heart at a coarse resolution, its LV and septum beating ``gain`` times harder;
    ``overrides`` are config sections merged in (e.g. ``material={"bulk_ratio": 1.0}``)."""
    from heartsteer.clinical.volumes import cavity_volumes_ml, heart_parts, tet_volumes
    from heartsteer.config import deep_merge, load_config
    from heartsteer.dynamics import simulate
    from heartsteer.scenes import build_scene

    over = deep_merge({"mesh": {"resolution": 0.6},
                       "heartbeat": {"gains": {"lv_free_wall": gain, "septum": gain}}}, overrides)
    cfg = load_config(scene="heart", overrides=over)
    scene = build_scene(cfg)
    traj = simulate(scene.model, dt=2e-3, duration=cfg["heartbeat"]["period"], solver=scene.solver, output_every=5)
    v0 = tet_volumes(traj.positions[0], scene.mesh.cells)
    ratio = min(float((tet_volumes(x, scene.mesh.cells) / v0).min()) for x in traj.positions)
    lv = cavity_volumes_ml(traj.positions, heart_parts(scene.mesh).lv_endo)
    return ratio, float((lv[0] - lv.min()) / lv[0]), scene


def diagonal_blocks(A: np.ndarray, n: int) -> np.ndarray:
    """Each node's 3×3 diagonal block of a dense (3n × 3n) matrix, packed (xx, xy, xz, yy, yz, zz)."""
    return np.array([[A[3 * i, 3 * i], A[3 * i, 3 * i + 1], A[3 * i, 3 * i + 2],
                      A[3 * i + 1, 3 * i + 1], A[3 * i + 1, 3 * i + 2], A[3 * i + 2, 3 * i + 2]]
                     for i in range(n)])
