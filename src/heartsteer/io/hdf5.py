"""HDF5 trajectories (ARCHITECTURE §6, contract).

The mesh and springs are stored once, the motion per sample. Files are
written to a temporary name and renamed when complete; the root attribute
``complete`` is set last, and :func:`read` refuses a file without it.

Storage (issue #19): every dataset of more than :data:`COMPRESS_MIN_BYTES` is chunked
and compressed losslessly with HDF5's own filters, byte shuffle then gzip
(:func:`dataset_options`), which every HDF5 reader decodes (h5py, h5dump, MATLAB,
HDFView) with no plugin; the values read back are bit for bit the ones written, with
the dtypes and shapes of the contract. The motion (``/positions``, ``/velocities``,
``/control/forces``, shape (T, n, 3)) is chunked by sample, so reading one frame
inflates one chunk and reading the whole file streams the chunks in order.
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
from numpy.typing import ArrayLike, NDArray

from heartsteer import __version__
from heartsteer.errors import InputError
from heartsteer.io.atomic import atomic_path
from heartsteer.io.tables import TARGET_DTYPE

UNITS = {"length": "mm", "time": "s", "mass": "g", "force": "g*mm/s^2"}

#: Datasets smaller than this (bytes) are stored contiguous: a chunk index and filter
#: header would cost more than compression saves.
COMPRESS_MIN_BYTES = 4096
#: gzip level: 4 keeps nearly all of level 9's ratio on these arrays in much less time.
GZIP_LEVEL = 4
#: Aim of a chunk's size (bytes): large enough for gzip, small enough that reading a few
#: samples does not inflate the whole file.
CHUNK_BYTES = 1 << 16


def _chunks(shape: tuple[int, ...], itemsize: int, chunk_bytes: int = CHUNK_BYTES) -> tuple[int, ...]:
    """Chunk shape: whole rows along the first axis (one sample of a (T, n, 3) motion per
    chunk once a sample is ``chunk_bytes`` or more), splitting a row only when one row
    alone exceeds 16 × ``chunk_bytes``."""
    if len(shape) == 0:
        return ()
    row = int(np.prod(shape[1:], dtype=np.int64)) * itemsize if len(shape) > 1 else itemsize
    if row <= 0:
        return tuple(max(1, d) for d in shape)
    if row > 16 * chunk_bytes and len(shape) > 1:
        inner = int(np.prod(shape[2:], dtype=np.int64)) * itemsize
        return (1, max(1, min(shape[1], (16 * chunk_bytes) // max(1, inner))), *shape[2:])
    k = max(1, min(shape[0], chunk_bytes // row))
    return (k, *shape[1:])


def dataset_options(data: NDArray) -> dict[str, Any]:
    """Keyword arguments for ``h5py.Group.create_dataset`` that store ``data`` chunked,
    shuffled and gzip-compressed (lossless), or ``{}`` for a small or empty array."""
    data = np.asarray(data)
    if data.nbytes < COMPRESS_MIN_BYTES or data.size == 0 or data.dtype.kind in "OUS":
        return {}
    return {"chunks": _chunks(data.shape, data.dtype.itemsize), "shuffle": True,
            "compression": "gzip", "compression_opts": GZIP_LEVEL}


def create_dataset(group: h5py.Group, name: str, data: ArrayLike) -> h5py.Dataset:
    """``group.create_dataset(name, data=data)`` with :func:`dataset_options`."""
    data = np.asarray(data)
    return group.create_dataset(name, data=data, **dataset_options(data))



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
                create_dataset(g, key, np.asarray(mesh[key], dtype))
            for key, value in mesh.items():
                if key not in g:
                    create_dataset(g, key, value)
            g = f.create_group("springs")
            for key, dtype in (("index", np.int64), ("rest_length", np.float64),
                               ("stiffness", np.float64), ("damping", np.float64), ("kind", np.int8)):
                create_dataset(g, key, np.asarray(springs[key], dtype))
            for key, value in springs.items():
                if key not in g:
                    create_dataset(g, key, value)
            create_dataset(f, "time", time)
            create_dataset(f, "positions", positions)
            create_dataset(f, "velocities", velocities)
            if control_forces is not None or targets is not None:
                c = f.create_group("control")
                if control_forces is not None:
                    create_dataset(c, "forces", np.asarray(control_forces, float))
                if targets is not None:
                    create_dataset(c, "targets", np.asarray(targets, TARGET_DTYPE))
            for key, value in (extra or {}).items():
                create_dataset(f, key, value)
            f.attrs["units"] = json.dumps(UNITS)
            f.attrs["dt"] = float(dt)
            f.attrs["integrator"] = str(integrator)
            f.attrs["heartsteer_version"] = __version__
            f.attrs["config_sha256"] = config_sha256(config)
            f.attrs["config_json"] = json.dumps(config, sort_keys=True, default=str)
            f.attrs["created_utc"] = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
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
