"""heartsteer.cli._common.Progress in a real stage: ``heartsteer simulate`` logs plain lines
(Progress itself is tests/unit/cli/test_progress.py's)."""

from __future__ import annotations

from heartsteer.cli.main import main
from tests.unit.cli.test_progress import LINE


def test_a_stage_logs_plain_lines(tmp_path, capsys):
    """What a Snakemake log gets from a real stage (stderr is not a terminal under capsys)."""
    assert main(["simulate", "--scene", "thin_shell", "--duration", "0.05",
                 "--out", str(tmp_path / "shell.h5")]) == 0
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = [LINE.match(line) for line in err.splitlines() if "%" in line]
    assert lines and all(lines), err
    assert (lines[0]["desc"], lines[0]["total"], lines[0]["unit"]) == ("simulate thin_shell", "50", "steps")
    assert lines[-1]["done"] == "50" and lines[-1]["pct"] == "100"
