"""The ``report:`` section of a config file: what the pages show.

```yaml
report:
  frames: [0, 7, 13]      # image frames of the contour overlays (default: ED, ES and the target frames, at most 4)
  nodes: [120, 845]       # control nodes whose paths are drawn (default: chosen, see n_nodes)
  n_nodes: 4              # how many control nodes to choose when nodes is not given
  snapshot_frames: [0, 7] # frames of the 3D snapshots (default: ED and ES)
  snapshots: true         # render 3D snapshots off screen (pyvista)
  interactive: true       # embed the interactive 3D view
  overlay_width: 900      # px: segmentation overlays are scaled down to this width
```
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from heartsteer.errors import ConfigError

__all__ = ["ReportOptions", "read_report_config", "report_options"]

_KEYS = ("frames", "nodes", "n_nodes", "snapshot_frames", "snapshots", "interactive", "overlay_width")


@dataclass(frozen=True)
class ReportOptions:
    """Validated ``report:`` options (see the module docstring)."""

    frames: tuple[int, ...] | None = None
    nodes: tuple[int, ...] | None = None
    n_nodes: int = 4
    snapshot_frames: tuple[int, ...] | None = None
    snapshots: bool = True
    interactive: bool = True
    overlay_width: int = 900


def _int_list(key: str, value) -> tuple[int, ...] | None:
    if value is None:
        return None
    if not isinstance(value, (list, tuple)) or not value or not all(
            isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value):
        raise ConfigError(f"config key report.{key}: expected a non-empty list of integers >= 0, got {value!r}")
    return tuple(int(v) for v in value)


def _positive_int(key: str, value, lo: int = 1) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < lo:
        raise ConfigError(f"config key report.{key}: expected an integer >= {lo}, got {value!r}")
    return int(value)


def _bool(key: str, value) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"config key report.{key}: expected true or false, got {value!r}")
    return value


def report_options(section: dict | None = None) -> ReportOptions:
    """Validate a ``report:`` mapping and fill the defaults.

    Raises
    ------
    ConfigError
        An unknown key or a value of the wrong kind, naming the key.
    """
    if section is not None and not isinstance(section, dict):
        raise ConfigError("config key report: expected a mapping")
    section = dict(section or {})
    unknown = sorted(set(section) - set(_KEYS))
    if unknown:
        raise ConfigError(f"config key report.{unknown[0]}: unknown key (known: {', '.join(_KEYS)})")
    d = ReportOptions()
    return ReportOptions(
        frames=_int_list("frames", section.get("frames")),
        nodes=_int_list("nodes", section.get("nodes")),
        n_nodes=_positive_int("n_nodes", section.get("n_nodes", d.n_nodes)),
        snapshot_frames=_int_list("snapshot_frames", section.get("snapshot_frames")),
        snapshots=_bool("snapshots", section.get("snapshots", d.snapshots)),
        interactive=_bool("interactive", section.get("interactive", d.interactive)),
        overlay_width=_positive_int("overlay_width", section.get("overlay_width", d.overlay_width), 100),
    )


def read_report_config(path: str | os.PathLike[str] | None) -> ReportOptions:
    """The ``report:`` section of a YAML config (other sections are left to their stages)."""
    if path is None:
        return ReportOptions()
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config ({exc.strerror or exc})") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({type(exc).__name__})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config must be a mapping")
    section = data.get("report") or {}
    if not isinstance(section, dict):
        raise ConfigError(f"{path}: config key report must be a mapping")
    return report_options(section)
