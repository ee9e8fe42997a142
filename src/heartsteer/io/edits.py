"""Edits (dragged targets, predefined poses) as YAML, and image targets as HDF5.

**Edits YAML** (ARCHITECTURE §8, contract), for any scene: a list, or a mapping
whose ``edits:`` key holds the list (so a scene config may carry its edits)::

    edits:
      - node: 210              # or nearest_to: [x, y, z] (mm; pilot position at `time`,
                               #    or the rest position with nearest_in: rest)
        time: 0.20             # s: when the drag starts (T)
        target: [12.0, 3.5, -40.0]   # mm; or offset: [dx, dy, dz] (from the node's pilot
                                     #    position at the end of the window)
        window: 0.15           # s, optional; default alpha * distance
        radius: 0.5            # mm, r_D, optional
        weight: 1.0            # optional, >= 0
        normal: [0, 0, 1]      # optional: only the error in this plane counts
      - nodes: [5, 6, 7]       # a predefined pose: several nodes with one target each
        time: 0.30
        targets: [[...], [...], [...]]   # or offsets: [...] (one for all, or one each)

:func:`read` checks the structure (types, one node source and one target kind per
edit) and returns plain dicts; :func:`heartsteer.control.targets.resolve_edits`
checks them against the model and the pilot (node ids, time span, finiteness).

**Image targets** ``targets.h5`` (written by registration, read by control)::

    /targets/node    (P,) int64     control node of each target
    /targets/time    (P,) float64   s: when the target is due (the frame's time)
    /targets/target  (P, 3) float64 mm, the target position
    /targets/frame   (P,) int64     image frame (0-based)
    /targets/slice   (P,) int64     slice id (SliceInfoFile)
    /targets/weight  (P,) float64   >= 0
    /targets/normal  (P, 3) float64 unit slice normal: only the in-plane error counts
                                    (a row of zeros: a ball target)
    /targets/radius  (P,) float64   optional, r_D in mm (default: control.radius)
    attrs: units (JSON), complete = True (set last)

Written to a temporary name and renamed when complete, like every heartsteer file.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from heartsteer.errors import InputError
from heartsteer.io import yamlfile
from heartsteer.io.atomic import atomic_path

_KEYS = {"node", "nodes", "nearest_to", "nearest_in", "time", "target", "targets", "offset",
         "offsets", "window", "radius", "weight", "normal"}

TARGET_COLUMNS = ("node", "time", "target", "frame", "slice", "weight", "normal")


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _is_vec3(x) -> bool:
    return isinstance(x, (list, tuple)) and len(x) == 3 and all(_is_number(v) for v in x)


def validate_edits(edits, *, where: str = "edits") -> list[dict]:
    """Check the structure of an edits list; return it as a list of dicts.

    Raises
    ------
    InputError
        Naming the edit and the key: unknown keys, missing ``time``, no or two
        node sources (``node``/``nodes``/``nearest_to``), no or two target kinds
        (``target(s)``/``offset(s)``), values of the wrong type, NaN or infinite
        numbers, negative weights, non-positive radii or windows.
    """
    if isinstance(edits, dict):
        if "edits" not in edits:
            raise InputError(f"{where}: expected a list of edits or a mapping with an 'edits' key")
        edits = edits["edits"]
    if edits is None:
        return []
    if not isinstance(edits, list):
        raise InputError(f"{where}: expected a list of edits, got {type(edits).__name__}")
    out = []
    for i, e in enumerate(edits):
        what = f"{where}: edit #{i}"
        if not isinstance(e, dict):
            raise InputError(f"{what}: expected a mapping, got {type(e).__name__}")
        unknown = sorted(set(e) - _KEYS)
        if unknown:
            raise InputError(f"{what}: unknown key {unknown[0]!r}")
        if "time" not in e or not _is_number(e["time"]) or not math.isfinite(e["time"]):
            raise InputError(f"{what}: time must be a finite number of seconds, got {e.get('time')!r}")
        sources = [k for k in ("node", "nodes", "nearest_to") if k in e]
        if len(sources) != 1:
            raise InputError(f"{what}: give exactly one of node, nodes, nearest_to (got {sources or 'none'})")
        kinds = [k for k in ("target", "targets", "offset", "offsets") if k in e]
        if len(kinds) != 1:
            raise InputError(f"{what}: give exactly one of target, targets, offset, offsets (got {kinds or 'none'})")
        if "node" in e and (isinstance(e["node"], bool) or not isinstance(e["node"], int)):
            raise InputError(f"{what}: node must be an integer id, got {e['node']!r}")
        if "nodes" in e and (not isinstance(e["nodes"], list) or not e["nodes"]
                             or any(isinstance(v, bool) or not isinstance(v, int) for v in e["nodes"])):
            raise InputError(f"{what}: nodes must be a non-empty list of integer ids")
        if "nearest_to" in e:
            v = e["nearest_to"]
            if not (_is_vec3(v) or (isinstance(v, list) and v and all(_is_vec3(p) for p in v))):
                raise InputError(f"{what}: nearest_to must be [x, y, z] or a list of them (mm)")
        if e.get("nearest_in", "pilot") not in ("pilot", "rest"):
            raise InputError(f"{what}: nearest_in must be 'pilot' or 'rest', got {e['nearest_in']!r}")
        kind = kinds[0]
        vecs = [e[kind]] if kind in ("target", "offset") else e[kind]
        if kind in ("target", "offset") and not _is_vec3(e[kind]):
            raise InputError(f"{what}: {kind} must be [x, y, z] (mm), got {e[kind]!r}")
        if kind in ("targets", "offsets") and (not isinstance(vecs, list) or not vecs
                                               or not all(_is_vec3(v) for v in vecs)):
            raise InputError(f"{what}: {kind} must be a list of [x, y, z] (mm)")
        for v in vecs:
            if not all(math.isfinite(x) for x in v):
                raise InputError(f"{what}: {kind} has a non-finite value {v!r}")
        for key, ok, expected in (("window", lambda x: x > 0, "> 0 s"), ("radius", lambda x: x > 0, "> 0 mm"),
                                  ("weight", lambda x: x >= 0, ">= 0")):
            if key in e and e[key] is not None:
                x = e[key]
                if not _is_number(x) or not math.isfinite(x) or not ok(x):
                    raise InputError(f"{what}: {key} must be a finite number {expected}, got {x!r}")
        if "normal" in e and e["normal"] is not None:
            n = e["normal"]
            if not _is_vec3(n) or not all(math.isfinite(x) for x in n) or not any(x != 0 for x in n):
                raise InputError(f"{what}: normal must be a non-zero [nx, ny, nz], got {n!r}")
        out.append(dict(e))
    return out


def read(path: str | os.PathLike[str]) -> list[dict]:
    """Read an edits YAML file (a list, or a mapping with an ``edits:`` list).

    Raises
    ------
    InputError
        If the file is missing or not valid YAML, or an edit is malformed (see
        :func:`validate_edits`); the message names the file.
    """
    path = Path(path)
    data = yamlfile.load(path, what="edits")
    if data is None:
        raise InputError(f"{path}: no edits")
    return validate_edits(data, where=str(path))


def write(path: str | os.PathLike[str], edits: list[dict]) -> Path:
    """Write edits as YAML (``edits:`` mapping), atomically."""
    edits = validate_edits(_plain(edits), where=str(path))
    with atomic_path(path) as tmp:
        tmp.write_text(yaml.safe_dump({"edits": edits}, sort_keys=False))
    return Path(path)


def _plain(x):
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    return x


# -- image targets ----------------------------------------------------------------

def write_target_table(path: str | os.PathLike[str], *, node: ArrayLike, time: ArrayLike, target: ArrayLike,
                  frame: ArrayLike | None = None, slice: ArrayLike | None = None,
                  weight: ArrayLike | None = None, normal: ArrayLike | None = None,
                  radius: ArrayLike | None = None) -> Path:
    """Write an image-targets file (layout in the module docstring)."""
    import h5py

    node = np.asarray(node, np.int64).ravel()
    P = len(node)
    cols = {
        "node": node,
        "time": np.asarray(time, float).reshape(P),
        "target": np.asarray(target, float).reshape(P, 3),
        "frame": np.asarray(np.full(P, -1) if frame is None else frame, np.int64).reshape(P),
        "slice": np.asarray(np.full(P, -1) if slice is None else slice, np.int64).reshape(P),
        "weight": np.asarray(np.ones(P) if weight is None else weight, float).reshape(P),
        "normal": np.asarray(np.zeros((P, 3)) if normal is None else normal, float).reshape(P, 3),
    }
    if radius is not None:
        cols["radius"] = np.asarray(radius, float).reshape(P)
    from heartsteer.io.hdf5 import create_dataset

    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            g = f.create_group("targets")
            for key, value in cols.items():
                create_dataset(g, key, value)  # chunked, shuffled, gzip: lossless
            f.attrs["units"] = json.dumps({"length": "mm", "time": "s"})
            f.attrs["complete"] = True
    return Path(path)


def read_target_table(path: str | os.PathLike[str]) -> dict[str, NDArray]:
    """Read an image-targets file: a dict of the columns (``radius`` only if stored).

    Raises
    ------
    InputError
        Missing or incomplete file, a missing column, or columns of different lengths.
    """
    from heartsteer.io.hdf5 import open_complete

    path = Path(path)
    with open_complete(path, "targets") as f:
        if "targets" not in f:
            raise InputError(f"{path}: no /targets group")
        g = f["targets"]
        missing = [c for c in ("node", "time", "target") if c not in g]
        if missing:
            raise InputError(f"{path}: /targets/{missing[0]} is missing")
        out = {k: g[k][()] for k in g}
    P = len(out["node"])
    for key, value in out.items():
        if len(value) != P:
            raise InputError(f"{path}: /targets/{key} has {len(value)} rows, /targets/node has {P}")
    out.setdefault("frame", np.full(P, -1, np.int64))
    out.setdefault("slice", np.full(P, -1, np.int64))
    out.setdefault("weight", np.ones(P))
    out.setdefault("normal", np.zeros((P, 3)))
    return out
