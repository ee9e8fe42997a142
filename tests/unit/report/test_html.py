"""The patient and study pages: self-contained, escaped, and clean in a real browser."""

import base64
import re

import numpy as np
import pytest

from heartsteer.report.data import load_results
from heartsteer.report.options import ReportOptions, report_options
from heartsteer.report.patient import build_patient_page, summary_rows
from heartsteer.report.study import write_study_report
from tests.unit.report._chromium import load_page
from tests.unit.report._results import fixture_metrics

EVIL = "<script>alert(1)</script>"
_URL_ATTR = re.compile(r"""(?:src|href|action|poster|data)\s*=\s*["']?\s*(?:https?:)?//""", re.IGNORECASE)
_CSS_URL = re.compile(r"url\(\s*['\"]?\s*(?:https?:)?//", re.IGNORECASE)


def assert_self_contained(html: str) -> list[str]:
    """No external resource; every image inline PNG or WebP (its bytes what its type says).
    Returns the images' base64 payloads."""
    assert not _URL_ATTR.search(html), _URL_ATTR.search(html).group(0)
    assert not _CSS_URL.search(html)
    assert "<link" not in html.lower() and "@import" not in html
    assert re.search(r"<script[^>]*\bsrc\s*=", html, re.IGNORECASE) is None
    srcs = re.findall(r"<img[^>]*\bsrc=\"([^\"]*)\"", html)
    assert srcs and all(s.startswith(("data:image/png;base64,", "data:image/webp;base64,")) for s in srcs)
    payloads = [s.split(",", 1)[1] for s in srcs]
    for src, p in zip(srcs, payloads):
        raw = base64.b64decode(p)
        if src.startswith("data:image/png"):
            assert raw[:8] == b"\x89PNG\r\n\x1a\n"
        else:
            assert raw[:4] == b"RIFF" and raw[8:12] == b"WEBP"
    return payloads


@pytest.fixture(scope="module")
def page(results, tmp_path_factory):
    root, _ = results
    res = load_results(root, images=root / "segment", metrics=fixture_metrics(EVIL))
    html = build_patient_page(res, ReportOptions(frames=(0, 4), snapshot_frames=(4,)))
    out = tmp_path_factory.mktemp("page") / "report.html"
    out.write_text(html, encoding="utf-8")
    return out, html


def test_page_is_self_contained_and_escapes_the_patient_id(page):
    _, html = page
    payloads = assert_self_contained(html)
    # overlays of 8 slices + registration + distances + contour overlay + paths + effort + 1 snapshot
    assert len(payloads) == 8 + 6
    assert EVIL not in html
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html
    assert html.count("<script") == 2                 # the viewer's JSON and its code, nothing else
    assert "Content-Security-Policy" in html


def test_page_summary_shows_the_metrics(page):
    _, html = page
    distance, rows = summary_rows(fixture_metrics("p"))
    assert [r["change"] for r in distance] == ["-1", "-1", "+0.25"]
    assert [r["css"] for r in distance] == ["better", "better", "worse"]
    reached = next(r for r in rows if r["name"] == "reached_fraction")
    assert (reached["value"], reached["unit"]) == ("75.0", "%")
    assert "1234" in html and "µN²·s" in html and "from metrics.json" in html


def test_the_report_stage_time_is_not_shown_as_zero_on_its_own_page():
    """The page is written within the report stage, before that stage's time is known
    (``heartsteer run`` records it in metrics.json afterwards): it says so rather than 0 s."""
    metrics = fixture_metrics("p")
    metrics["timing_s"]["report"] = 0.0
    _, rows = summary_rows(metrics)
    shown = {r["name"]: (r["value"], r["unit"]) for r in rows if r["group"] == "timing_s"}
    assert shown["report"] == ("this page", "(metrics.json)")
    assert shown["control"] == ("4", "s")
    metrics["timing_s"]["report"] = 5.0              # a page written again later shows it
    _, rows = summary_rows(metrics)
    assert next(r for r in rows if r["name"] == "report")["value"] == "5"


def test_viewer_data_is_json_in_the_page(page):
    import json

    _, html = page
    m = re.search(r'<script type="application/json" id="viewer-data">(.*?)</script>', html, re.DOTALL)
    data = json.loads(m.group(1))
    assert data["n_frames"] == 20 and data["run_names"] == ["pilot", "controlled"]
    assert data["deviation_max"] > 0


def test_page_loads_in_chromium_without_console_errors(page, tmp_path):
    path, _ = page
    run = load_page(path, screenshot=tmp_path / "shot.png", size=(1400, 3000))
    assert run.console == []
    # the viewer's script ran and drew at least once
    drawn = re.search(r'id="v-canvas"[^>]*data-drawn="(\d+)"', run.dom)
    assert drawn and int(drawn.group(1)) >= 1
    from PIL import Image

    img = np.asarray(Image.open(run.screenshot).convert("L"))
    assert img.shape == (3000, 1400) and img.std() > 10     # a page, not a blank window


def test_study_page(results, tmp_path):
    root, _ = results
    (root / "metrics.json").write_text(__import__("json").dumps(fixture_metrics(EVIL)), encoding="utf-8")
    try:
        out = write_study_report([root, root], tmp_path / "study" / "report.html", labels=[EVIL, "b & c"])
    finally:
        (root / "metrics.json").unlink()
    html = out.read_text(encoding="utf-8")
    assert_self_contained(html)
    assert EVIL not in html and "b &amp; c" in html
    assert html.count("&lt;script&gt;alert(1)&lt;/script&gt;") >= 2   # label and patient id
    assert ">75<" in html.replace(" ", "")       # reached fraction as %
    assert ">1.125<" in html.replace(" ", "") and "jerk ratio, 10 ms" in html   # the jerk ratio at the output
    run = load_page(out)
    assert run.console == []


def test_report_options_refuse_bad_keys():
    assert report_options({"frames": [0, 3], "n_nodes": 2}).frames == (0, 3)
    with pytest.raises(ValueError, match="report.frame: unknown key"):
        report_options({"frame": [0]})
    with pytest.raises(ValueError, match="report.n_nodes"):
        report_options({"n_nodes": 0})
