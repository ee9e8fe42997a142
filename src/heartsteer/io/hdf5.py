"""HDF5 trajectories (ARCHITECTURE §6, contract).

The mesh and springs are stored once, the motion per sample. Files are
written to a temporary name and renamed when complete; the root attribute
``complete`` is set last, and :func:`read` refuses a file without it.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from numpy.typing import NDArray

from heartsteer import __version__
from heartsteer.errors import InputError
from heartsteer.io._atomic import atomic_path
from heartsteer.io._tables import TARGET_DTYPE

UNITS = {"length": "mm", "time": "s", "mass": "g", "force": "g*mm/s^2"}



@dataclass(eq=False)
class TrajectoryFile:
    """Everything a trajectory file holds, as arrays.

    ``mesh`` has keys points, cells, node_labels, mass, fixed (and any extra
    datasets found under /mesh); ``springs`` has index, rest_length,
    stiffness, damping, kind (and extras such as activation_strain).
    """

    mesh: dict[str, NDArray]
    springs: dict[str, NDArray]
    time: NDArray[np.float64]
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]
    attrs: dict[str, Any] = field(default_factory=dict)
    control_forces: NDArray[np.float64] | None = None
    targets: NDArray | None = None
    extra: dict[str, NDArray] = field(default_factory=dict)

    @property
    def config(self) -> dict:
        """The configuration the run was made with (stored as JSON)."""
        return json.loads(self.attrs.get("config_json", "{}"))


def config_sha256(config: dict) -> str:
    import hashlib

    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()


def write(
    path: str | os.PathLike[str],
    *,
    mesh: dict[str, NDArray],
    springs: dict[str, NDArray],
    time: NDArray[np.float64],
    positions: NDArray[np.float64],
    velocities: NDArray[np.float64],
    dt: float,
    integrator: str,
    wall_time_s: float,
    config: dict | None = None,
    control_forces: NDArray[np.float64] | None = None,
    targets: NDArray | None = None,
    extra: dict[str, NDArray] | None = None,
    attrs: dict[str, Any] | None = None,
) -> Path:
    """Write a trajectory file atomically. Returns the final path.

    Parameters
    ----------
    mesh : dict
        ``points`` (n, 3) mm, ``cells`` (m, 3|4), ``node_labels`` (n,) int8,
        ``mass`` (n,) g, ``fixed`` (n,) bool; extra arrays are stored too.
    springs : dict
        ``index`` (s, 2), ``rest_length``, ``stiffness``, ``damping``, ``kind``.
    time : (T,) s; positions, velocities : (T, n, 3)
    control_forces : (T, n, 3), optional
        The force actually applied (controlled runs).
    targets : structured array of :data:`TARGET_DTYPE`, optional
    extra : dict, optional
        More datasets at the root (e.g. ``frames/time``, ``cg_iterations``).
    """
    config = config or {}
    time = np.asarray(time, float)
    positions = np.asarray(positions, float)
    velocities = np.asarray(velocities, float)
    n = len(mesh["points"])
    if positions.shape != (len(time), n, 3) or velocities.shape != positions.shape:
        raise InputError(
            f"trajectory shapes disagree: time {time.shape}, positions {positions.shape}, "
            f"velocities {velocities.shape}, {n} nodes")
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            g = f.create_group("mesh")
            for key, dtype in (("points", np.float64), ("cells", np.int64), ("node_labels", np.int8),
                               ("mass", np.float64), ("fixed", np.bool_)):
                g.create_dataset(key, data=np.asarray(mesh[key], dtype))
            for key, value in mesh.items():
                if key not in g:
                    g.create_dataset(key, data=np.asarray(value))
            g = f.create_group("springs")
            for key, dtype in (("index", np.int64), ("rest_length", np.float64),
                               ("stiffness", np.float64), ("damping", np.float64), ("kind", np.int8)):
                g.create_dataset(key, data=np.asarray(springs[key], dtype))
            for key, value in springs.items():
                if key not in g:
                    g.create_dataset(key, data=np.asarray(value))
            f.create_dataset("time", data=time)
            chunks = (1, n, 3) if len(time) > 1 else None
            f.create_dataset("positions", data=positions, chunks=chunks)
            f.create_dataset("velocities", data=velocities, chunks=chunks)
            if control_forces is not None or targets is not None:
                c = f.create_group("control")
                if control_forces is not None:
                    c.create_dataset("forces", data=np.asarray(control_forces, float), chunks=chunks)
                if targets is not None:
                    c.create_dataset("targets", data=np.asarray(targets, TARGET_DTYPE))
            for key, value in (extra or {}).items():
                f.create_dataset(key, data=np.asarray(value))
            f.attrs["units"] = json.dumps(UNITS)
            f.attrs["dt"] = float(dt)
            f.attrs["integrator"] = str(integrator)
            f.attrs["heartsteer_version"] = __version__
            f.attrs["config_sha256"] = config_sha256(config)
            f.attrs["config_json"] = json.dumps(config, sort_keys=True, default=str)
            f.attrs["created_utc"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
            f.attrs["wall_time_s"] = float(wall_time_s)
            for key, value in (attrs or {}).items():
                f.attrs[key] = value
            f.attrs["complete"] = True
    return Path(path)


def open_complete(path: str | os.PathLike[str], what: str = "trajectory") -> h5py.File:
    """Open a heartsteer HDF5 file for reading.

    Raises
    ------
    InputError
        If the file is missing, not HDF5, or was not completely written (its
        ``complete`` attribute, set last by every writer, is absent).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such {what} file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise InputError(f"{path}: not a readable HDF5 file ({exc})") from None
    if not f.attrs.get("complete", False):
        f.close()
        raise InputError(f"{path}: incomplete {what} file (the writer did not finish)")
    return f


def read(path: str | os.PathLike[str], *, load_motion: bool = True) -> TrajectoryFile:
    """Read a trajectory file written by :func:`write`.

    Raises
    ------
    InputError
        If the file is missing, unreadable, or was not completely written.
    """
    path = Path(path)
    with open_complete(path) as f:
        try:
            mesh = {k: f["mesh"][k][()] for k in f["mesh"]}
            springs = {k: f["springs"][k][()] for k in f["springs"]}
            time = f["time"][()]
            if load_motion:
                positions = f["positions"][()]
                velocities = f["velocities"][()]
            else:
                positions = velocities = np.zeros((0, 0, 3))
            forces = targets = None
            if "control" in f:
                if "forces" in f["control"] and load_motion:
                    forces = f["control/forces"][()]
                if "targets" in f["control"]:
                    targets = f["control/targets"][()]
            extra = {}
            f.visititems(lambda name, obj: extra.__setitem__(name, obj[()])
                         if isinstance(obj, h5py.Dataset) and name.split("/")[0]
                         not in ("mesh", "springs", "control", "time", "positions", "velocities")
                         else None)
            attrs = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in f.attrs.items()}
            if "config_json" in attrs:
                try:
                    json.loads(attrs["config_json"])
                except (TypeError, ValueError):
                    raise InputError(f"{path}: the config_json attribute is not valid JSON") from None
        except KeyError as exc:
            raise InputError(f"{path}: not a heartsteer trajectory (missing {exc})") from None
    return TrajectoryFile(mesh=mesh, springs=springs, time=time, positions=positions,
                          velocities=velocities, attrs=attrs, control_forces=forces,
                          targets=targets, extra=extra)
