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

:class:`ReportOptions` declares the keys (:func:`heartsteer.options.opt`),
:data:`REPORT_SCHEMA` is generated from it and :func:`report_options` reads the
section with :func:`heartsteer.options.from_mapping`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from heartsteer.options import from_mapping, json_schema, opt

__all__ = ["REPORT_SCHEMA", "ReportOptions", "report_options"]

_FRAMES = {"nullable": True, "min_items": 1, "items": {"minimum": 0}}


@dataclass(frozen=True)
class ReportOptions:
    """What the report pages show (the ``report:`` section)."""

    frames: tuple[int, ...] | None = opt(
        None, "Image frames of the contour overlays (null: ED, ES and the target frames, at most 4).", **_FRAMES)
    nodes: tuple[int, ...] | None = opt(
        None, "Control nodes whose paths are drawn (null: n_nodes of them, chosen).", **_FRAMES)
    n_nodes: int = opt(4, "How many control nodes to choose when nodes is not given.", minimum=1)
    snapshot_frames: tuple[int, ...] | None = opt(
        None, "Frames of the 3D snapshots (null: ED and ES).", **_FRAMES)
    snapshots: bool = opt(True, "Render 3D snapshots off screen (pyvista).")
    interactive: bool = opt(True, "Embed the interactive 3D view.")
    overlay_width: int = opt(900, "px: segmentation overlays are scaled down to this width.", minimum=100)


#: JSON-Schema of the ``report:`` section, generated from :class:`ReportOptions`.
REPORT_SCHEMA: dict[str, Any] = json_schema(ReportOptions, title="report")


def report_options(section: dict | None = None) -> ReportOptions:
    """Validate a ``report:`` mapping and fill the defaults.

    Raises
    ------
    ConfigError
        An unknown key or a value of the wrong kind, naming the key
        (``config key report.n_nodes: 0 is less than the minimum of 1``).
    """
    return from_mapping(ReportOptions, section, "report")
