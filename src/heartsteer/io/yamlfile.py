"""Reading YAML files (configs, edits) with one loader and one kind of error."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import yaml

from heartsteer.errors import InputError


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e-3`` and ``2.0e4`` as floats.

    YAML 1.1 (PyYAML) wants a dot and a signed exponent (``1.0e+4``); people
    write ``2.0e4``, and a silently string-typed stiffness helps nobody.
    """


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


def load(path: str | os.PathLike[str], *, what: str = "config",
         error: type[InputError] = InputError) -> Any:
    """The YAML document in ``path`` (None when empty).

    Raises ``error`` naming the file when it cannot be read or is not valid YAML.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise error(f"{path}: cannot read {what} ({exc.strerror})") from None
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as exc:
        raise error(f"{path}: not valid YAML ({' '.join(str(exc).split())})") from None


def write(path: str | os.PathLike[str], data: dict, *, header: str = "") -> Path:
    """Write a mapping as block YAML (keys in order), atomically; ``header`` as ``#`` comment lines."""
    from heartsteer.io.atomic import atomic_path

    lines = "".join(f"# {line}\n" for line in header.splitlines()) if header else ""
    with atomic_path(path) as tmp:
        tmp.write_text(lines + yaml.safe_dump(data, sort_keys=False, default_flow_style=False), encoding="utf-8")
    return Path(path)
