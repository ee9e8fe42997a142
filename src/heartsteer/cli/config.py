"""``heartsteer config``: write one run's stage config file, checked against every stage's schema.

    heartsteer config [--base FILE] [--set JSON ...] --out FILE.yaml

The workflow keeps its stage settings in its own config (``settings:`` and a study's
``runs:``) and hands each stage a file (``--config``). This command merges, in order,
``--base`` (a stage config YAML) and each ``--set`` (a JSON mapping, deep-merged),
checks the result the way the stages will read it, and writes it (all or nothing) so
that a typo fails the run before any stage starts. Sections:

    simulation keys   mesh, material, simulation, anchors, heartbeat, solver (heartsteer.config.SCHEMA)
    segment:          method and heartsteer.imaging.segment.SEGMENT_SCHEMA
    register:         heartsteer.registration.REGISTER_SCHEMA
    control:          heartsteer.control.options.CONTROL_SCHEMA
    report:           heartsteer.report.options.REPORT_SCHEMA

``scene`` is not accepted: each stage decides its scene (the patient heart).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

#: Sections besides the simulation keys.
STAGE_SECTIONS = ("segment", "register", "control", "report")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "config", help="write a stage config file (for --config) from a base file and JSON overrides",
        description="Merge a base stage config and JSON overrides, check every section, write YAML.")
    p.add_argument("--base", type=Path, metavar="FILE", help="stage config YAML to start from")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="JSON",
                   help="JSON mapping deep-merged over the base (repeatable, applied in order)")
    p.add_argument("--out", type=Path, required=True, metavar="FILE.yaml", help="stage config to write")
    p.set_defaults(func=run)


def _parse(text: str, index: int) -> dict:
    from heartsteer.errors import ConfigError

    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"--set #{index}: not valid JSON ({exc.msg} at character {exc.pos})") from None
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(f"--set #{index}: a mapping of config keys is expected, got {type(value).__name__}")
    return value


def check(settings: dict) -> None:
    """Raise ConfigError naming the first key a stage would reject."""
    from heartsteer.cli.segment import METHODS
    from heartsteer.config import SCHEMA, validate
    from heartsteer.control import control_options
    from heartsteer.errors import ConfigError
    from heartsteer.imaging.segment import SegmentOptions
    from heartsteer.registration import register_options
    from heartsteer.report.options import report_options

    for key in settings:
        if key == "scene":
            raise ConfigError("config key scene: a stage config does not choose the scene")
        if key not in SCHEMA["properties"] and key not in STAGE_SECTIONS:
            raise ConfigError(f"config key {key}: unknown key")
    validate({k: v for k, v in settings.items() if k in SCHEMA["properties"]})
    for key in STAGE_SECTIONS:
        section = settings.get(key)
        if section is not None and not isinstance(section, dict):
            raise ConfigError(f"config key {key}: a mapping is expected, got {type(section).__name__}")
    segment = dict(settings.get("segment") or {})
    method = segment.pop("method", None)
    if method is not None and method not in METHODS:
        raise ConfigError(f"config key segment.method: {method!r} is not one of {', '.join(METHODS)}")
    SegmentOptions.from_mapping(segment)
    register_options(settings.get("register") or {})
    control_options(settings.get("control") or {})
    report_options(settings.get("report") or {})


def run(args: argparse.Namespace) -> int:
    import yaml

    from heartsteer.config import deep_merge, read_yaml
    from heartsteer.io.atomic import atomic_path

    settings = read_yaml(args.base) if args.base is not None else {}
    for i, text in enumerate(args.overrides, start=1):
        settings = deep_merge(settings, _parse(text, i))
    check(settings)
    # An empty section means the stage's defaults, as does a missing one.
    settings = {k: v for k, v in settings.items() if v != {}}
    with atomic_path(args.out) as tmp:
        header = "# Stage config written by `heartsteer config`; every stage of this run reads it (--config).\n"
        body = yaml.safe_dump(settings, sort_keys=False, default_flow_style=False) if settings else "{}\n"
        tmp.write_text(header + body, encoding="utf-8")
    return 0
