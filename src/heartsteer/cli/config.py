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

from heartsteer.cli._config_file import STAGE_SECTIONS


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
    """Raise ConfigError naming the first key a stage would reject (the stages' own loader's
    checks, :func:`heartsteer.cli._config_file.check_sections`, with no scene and no key
    beyond the simulation keys and the stage sections)."""
    from heartsteer.cli._config_file import check_sections
    from heartsteer.config import SCHEMA
    from heartsteer.errors import ConfigError
    from heartsteer.options import refuse_non_finite

    for key in settings:
        if key == "scene":
            raise ConfigError("config key scene: a stage config does not choose the scene")
        if key not in SCHEMA["properties"] and key not in STAGE_SECTIONS:
            raise ConfigError(f"config key {key}: unknown key")
    refuse_non_finite(settings)
    check_sections(settings)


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
