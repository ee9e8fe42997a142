"""The one loader of a stage config file (``--config``), for every stage and section.

Every stage (``segment``, ``register``, ``control``, ``edit``, ``report``) reads its
``--config`` file through :func:`read_stage_config`, and ``heartsteer config`` checks
the file it writes with :func:`check_sections`:

* the YAML is read once (:func:`heartsteer.config.read_yaml`: ``2.0e4`` is a number,
  errors name the file), and NaN or infinity anywhere is refused;
* a top-level key that is neither a simulation key (:data:`heartsteer.config.SCHEMA`)
  nor one of :data:`heartsteer.config.OTHER_STAGE_KEYS` is refused;
* every section is checked as its stage reads it: the simulation keys against the scene
  schema, ``segment:`` (besides its ``method`` and ``guidepoints``) by
  :class:`~heartsteer.imaging.segment.SegmentOptions`, ``register:``, ``control:`` and
  ``report:`` by their option classes (:mod:`heartsteer.options`).

So a typo in any section fails whichever stage meets the file first, with the same
message, instead of the stage that reads that section, minutes later.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

#: The stages' own sections (besides the simulation keys).
STAGE_SECTIONS = ("segment", "register", "control", "report")

#: ``heartsteer segment --method`` choices (also ``segment.method`` in a config).
SEGMENT_METHODS = ("opencv", "labels", "guidepoints")

#: Keys of ``segment:`` that the segment command reads itself (not SegmentOptions).
SEGMENT_COMMAND_KEYS = ("method", "guidepoints")


def read_stage_config(path: str | Path | None) -> dict[str, Any]:
    """Every section of the stage config at ``path``, each checked; ``{}`` for no file.

    Raises
    ------
    ConfigError
        Naming the file (unreadable, not YAML, not a mapping) or the first bad key, e.g.
        ``config key control.seek_angle.max_deg: 270 is greater than the maximum of 180``.
    """
    from heartsteer.config import check_top_level, read_yaml

    if path is None:
        return {}
    settings = read_yaml(path)
    check_top_level(settings)
    check_sections(settings, source=path)
    return settings


def section(settings: dict[str, Any], name: str) -> dict[str, Any]:
    """A copy of section ``name`` of checked ``settings`` (``{}`` when absent or empty)."""
    return dict(settings.get(name) or {})


def check_sections(settings: dict[str, Any], *, source: str | Path | None = None) -> None:
    """Raise ConfigError naming the first key that a stage would refuse: the simulation keys
    against the scene schema, and each stage section against its options."""
    from heartsteer.config import SCHEMA, validate
    from heartsteer.control import control_options
    from heartsteer.errors import ConfigError
    from heartsteer.imaging.segment import SegmentOptions
    from heartsteer.registration import register_options
    from heartsteer.report.options import report_options

    where = f"{source}: " if source is not None else ""
    validate({k: v for k, v in settings.items() if k in SCHEMA["properties"]})
    for key in STAGE_SECTIONS:
        value = settings.get(key)
        if value is not None and not isinstance(value, dict):
            raise ConfigError(f"{where}config key {key} must be a mapping, got {type(value).__name__}")
    segment = section(settings, "segment")
    method = segment.get("method")
    if method is not None and method not in SEGMENT_METHODS:
        raise ConfigError(f"config key segment.method: {method!r} is not one of {', '.join(SEGMENT_METHODS)}")
    guidepoints = segment.get("guidepoints")
    if guidepoints is not None and not isinstance(guidepoints, str):
        raise ConfigError(f"config key segment.guidepoints: a folder path is expected, got {guidepoints!r}")
    SegmentOptions.from_mapping({k: v for k, v in segment.items() if k not in SEGMENT_COMMAND_KEYS})
    register_options(section(settings, "register"))
    control_options(section(settings, "control"))
    report_options(section(settings, "report"))
