"""The README and the guide hold no measured figure typed by hand; docs/results.md is what the
stored benchmark results give."""

import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]


def _prose(text: str) -> str:
    """``text`` without its fenced code blocks and inline code."""
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    return re.sub(r"`[^`]*`", "", text)


#: A number with a decimal point, or any number with a unit of what the benchmarks measure.
MEASURED = re.compile(r"(?<![\w.§#-])(\d+\.\d+|\d+(?:\.\d+)?\s?(?:mm|ms|mL|µm|%|×|points?\b|s\b|MB|g\b))")


def _figures(path: Path) -> list[str]:
    prose = _prose(path.read_text(encoding="utf-8"))
    prose = prose.replace("Python 3.11", "Python")     # the required Python, not a measurement
    return MEASURED.findall(prose)


def test_the_readme_is_short_and_types_no_figure():
    readme = ROOT / "README.md"
    assert len(readme.read_text(encoding="utf-8").splitlines()) <= 150
    assert _figures(readme) == []
    assert "make demo" in readme.read_text(encoding="utf-8").splitlines()[3]


def test_the_guide_types_no_figure():
    assert _figures(ROOT / "docs" / "guide.md") == []


def test_the_figure_check_finds_figures():
    """The check itself: it catches what a results paragraph would type, not versions or sections."""
    def found(text):
        return MEASURED.findall(_prose(text))

    assert found("the LV endocardium lies 1.62 mm off") and found("EF within 3 points") and found("56 s per run")
    assert found("reached 40 % of them") and found("a 3.5× overhead")
    assert not found("ARCHITECTURE §12, issue #21, seeds 1–20, `0.5 mm` in code, two frames")


def test_results_page_is_what_the_stored_results_give():
    spec = importlib.util.spec_from_file_location("bench_results", ROOT / "bench" / "results.py")
    results = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(results)
    page = (ROOT / "docs" / "results.md").read_text(encoding="utf-8")
    assert page == results.render(), "docs/results.md is out of date: run .venv/bin/python bench/results.py"
    assert len(list((ROOT / "bench" / "results").glob("*.json"))) >= 4
    # every stored result has a section naming its command and commit
    for name in ("patient", "clinical", "population", "control"):
        assert f"bench/{name}.py" in page
