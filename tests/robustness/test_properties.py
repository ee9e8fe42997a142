"""Property tests (hypothesis): readers fail only with heartsteer's errors, GP files round-trip,
configs are valid or name their bad key, and random edits never give NaN.

Examples are few and derandomized so that the battery stays fast and repeatable.
"""

from __future__ import annotations

import contextlib
import gzip
import io
import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from heartsteer.cli.main import main
from heartsteer.config import SCHEMA, load_config, validate
from heartsteer.control import control_options
from heartsteer.errors import ConfigError, HeartsteerError, InputError
from heartsteer.imaging.segment import SegmentOptions
from heartsteer.imaging.stack import SliceContour
from heartsteer.io import dicom, gpfile, hdf5, nifti, yamlfile

#: ``HEARTSTEER_PROPERTY_EXAMPLES=500`` explores more (and randomly) when hunting bugs by hand.
_EXPLORE = int(os.environ.get("HEARTSTEER_PROPERTY_EXAMPLES", "0"))
FAST = settings(max_examples=_EXPLORE or 15, deadline=None, derandomize=not _EXPLORE,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@contextlib.contextmanager
def scratch():
    with tempfile.TemporaryDirectory(prefix="hs-prop-") as d:
        yield Path(d)


def quiet_main(argv) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main([str(a) for a in argv])
    return code, err.getvalue()


def only_heartsteer_errors(read, *args, **kwargs):
    """Run a reader: it returns, or raises a HeartsteerError; anything else fails the test."""
    try:
        return read(*args, **kwargs)
    except HeartsteerError as exc:
        assert str(exc).strip(), "an error without a message"
        return exc


# ----------------------------------------------------------------------------- readers


@FAST
@given(data=st.binary(min_size=0, max_size=3000))
def test_dicom_reader_on_random_bytes(data):
    with scratch() as d:
        (d / "image.dcm").write_bytes(data)
        assert isinstance(only_heartsteer_errors(dicom.read, d, patient_id="p"), InputError)
        (d / "image.dcm").write_bytes(b"\x00" * 128 + b"DICM" + data)  # past the preamble check
        assert isinstance(only_heartsteer_errors(dicom.read, d, patient_id="p"), InputError)


@FAST
@given(cut=st.floats(0.0, 0.999), flips=st.lists(st.tuples(st.floats(0, 0.999), st.integers(0, 255)),
                                                 max_size=4))
def test_dicom_reader_on_truncated_and_corrupted_files(phantom_patient, cut, flips):
    with scratch() as d:
        shutil.copytree(phantom_patient / "dicom", d / "dicom")
        victim = d / "dicom" / "slice_003" / "frame_002.dcm"
        raw = bytearray(victim.read_bytes())
        for where, byte in flips:
            raw[int(where * len(raw))] = byte
        victim.write_bytes(bytes(raw[: max(1, int(cut * len(raw)))] if cut > 0 else raw))
        result = only_heartsteer_errors(dicom.read, d / "dicom", patient_id="p")
        if not isinstance(result, HeartsteerError):   # a flip in the pixel data can leave a valid file
            assert len(result) == 4 and result.n_frames == 4


@FAST
@given(data=st.binary(max_size=2000), compress=st.booleans())
def test_nifti_reader_on_random_bytes(data, compress):
    with scratch() as d:
        (d / "p_4d.nii.gz").write_bytes(gzip.compress(data) if compress else data)
        assert isinstance(only_heartsteer_errors(nifti.read, d), InputError)


@FAST
@given(cut=st.floats(0.0, 1.0), flips=st.lists(st.tuples(st.integers(0, 347), st.integers(0, 255)), max_size=3))
def test_nifti_reader_on_truncated_and_corrupted_headers(phantom_patient, cut, flips):
    src = phantom_patient / "nifti"
    raw = bytearray(gzip.decompress((src / "rb01_4d.nii.gz").read_bytes()))
    for where, byte in flips:
        raw[where] = byte
    raw = raw[: int(cut * len(raw))] if cut < 1 else raw
    with scratch() as d:
        shutil.copy(src / "Info.cfg", d / "Info.cfg")
        (d / "rb01_4d.nii.gz").write_bytes(gzip.compress(bytes(raw)))
        result = only_heartsteer_errors(nifti.read, d)
        if not isinstance(result, HeartsteerError):
            assert all(np.isfinite(s.images).all() for s in result.slices) and result.n_frames >= 2


_TOKENS = st.sampled_from(["1.5", "-3", "nan", "inf", "-inf", "1e400", "SAX_LV_ENDOCARDIAL", "2", "0", "x",
                           "sliceID:", "frameID:", "ImagePositionPatient", "ImageOrientationPatient",
                           "PixelSpacing", "", "é", "\x00", "1,5", "0x10"])
_LINES = st.lists(st.lists(_TOKENS, max_size=20).map("\t".join), max_size=8).map("\n".join)


@FAST
@given(text=st.one_of(_LINES, st.text(max_size=400)), raw=st.binary(max_size=200))
def test_gp_and_slice_info_readers_on_random_text(text, raw):
    with scratch() as d:
        p = d / "GPFile_004.txt"
        for content in (text.encode("utf-8", "surrogatepass"), raw):
            p.write_bytes(content)
            result = only_heartsteer_errors(gpfile.read_gpfile, p)
            if not isinstance(result, HeartsteerError):
                assert all(r.frame == 4 and np.isfinite(r.points).all() for r in result)
            info = d / "SliceInfoFile.txt"
            info.write_bytes(content)
            result = only_heartsteer_errors(gpfile.read_slice_info, info)
            if not isinstance(result, HeartsteerError):
                assert result and all(np.isfinite(i.position).all() for i in result)


# ----------------------------------------------------------------------------- GP round trip

_KINDS = ["SAX_LV_ENDOCARDIAL", "SAX_LV_EPICARDIAL", "SAX_RV_FREEWALL", "SAX_RV_SEPTUM", "LAX_RV_EPICARDIAL",
          "RV_INSERT"]
_COORD = st.floats(-500.0, 500.0, allow_nan=False, allow_infinity=False)
_WEIGHT = st.one_of(st.sampled_from([0.0, 0.5, 1.0, 2.0]), st.floats(1e-3, 10.0))
_CONTOUR = st.tuples(st.integers(0, 3), st.integers(1, 12), st.sampled_from(_KINDS),
                     st.lists(st.tuples(_COORD, _COORD, _COORD, _WEIGHT), min_size=1, max_size=6))


@FAST
@given(contours=st.lists(_CONTOUR, min_size=1, max_size=8, unique_by=lambda c: c[:3]),
       decimals=st.integers(2, 8))
def test_gp_files_round_trip(contours, decimals):
    records = [SliceContour(f, s, k, np.array([p[:3] for p in pts]), np.array([p[3] for p in pts]))
               for f, s, k, pts in contours]
    with scratch() as d:
        gpfile.write_gpfiles(d, records, n_frames=4, decimals=decimals)
        back = gpfile.read_gpfiles(d)
    expected = sorted(records, key=lambda r: r.frame)  # within a frame the file order is the given order
    assert [(r.frame, r.slice_id, r.kind) for r in back] == [(r.frame, r.slice_id, r.kind) for r in expected]
    for a, b in zip(back, expected):
        np.testing.assert_allclose(a.points, b.points, rtol=0, atol=0.51 * 10.0 ** -decimals)
        np.testing.assert_allclose(a.weights, b.weights, rtol=1e-5, atol=1e-12)


@FAST
@given(n=st.integers(1, 5), data=st.data())
def test_slice_info_round_trips(n, data):
    infos = []
    for k in range(n):
        theta = data.draw(st.floats(0, 2 * np.pi))
        x = np.array([np.cos(theta), np.sin(theta), 0.0])
        y = np.array([0.0, 0.0, 1.0])
        pos = np.array(data.draw(st.tuples(_COORD, _COORD, _COORD)))
        sp = np.array(data.draw(st.tuples(st.floats(0.1, 5.0), st.floats(0.1, 5.0))))
        name = data.draw(st.from_regex(r"[A-Za-z0-9_.-]{1,20}", fullmatch=True))
        infos.append(gpfile.SliceInfo(name, k + 1, pos, np.concatenate([x, y]), sp))
    with scratch() as d:
        back = gpfile.read_slice_info(gpfile.write_slice_info(d / "SliceInfoFile.txt", infos))
    assert [(b.image_file, b.slice_id) for b in back] == [(i.image_file, i.slice_id) for i in infos]
    for a, b in zip(back, infos):
        for attr in ("position", "orientation", "pixel_spacing"):
            np.testing.assert_allclose(getattr(a, attr), getattr(b, attr), rtol=1e-9, atol=1e-9)


# ----------------------------------------------------------------------------- configs

_SECTIONS = [k for k, v in SCHEMA["properties"].items() if v.get("type") == "object"]
_SUBKEYS = sorted({sub for s in _SECTIONS for sub in SCHEMA["properties"][s].get("properties", {})})
_VALUE = st.one_of(st.none(), st.booleans(), st.integers(-3, 5000),
                   st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=4),
                   st.lists(st.floats(-1e4, 1e4), max_size=4))
_SECTION = st.dictionaries(st.one_of(st.sampled_from(_SUBKEYS), st.text(min_size=1, max_size=5)), _VALUE,
                           max_size=3)
_CONFIG = st.dictionaries(st.one_of(st.sampled_from([*_SECTIONS, "scene", "control", "register"]),
                                    st.text(min_size=1, max_size=6)),
                          st.one_of(_SECTION, _VALUE), max_size=3)

_NAMED_KEY = re.compile(r"^config key (.+?): \S")


@FAST
@given(user=_CONFIG)
def test_simulation_configs_are_valid_or_name_the_bad_key(user):
    with scratch() as d:
        path = d / "c.yaml"
        path.write_text(yaml.safe_dump(user))
        try:
            config = load_config(path, scene="thin_shell")
        except ConfigError as exc:
            m = _NAMED_KEY.match(str(exc))
            assert m, str(exc)
            key = m.group(1)
            assert "\n" not in str(exc)
            as_read = yamlfile.load(path)  # YAML reads some dumped keys back differently ('0E0' -> 0.0)
            shown = {str(k) if re.fullmatch(r"[\w-]+", str(k)) else repr(str(k)) for k in as_read}
            assert any(key == k or key.startswith(f"{k}.") for k in shown) or key == "(top level)", \
                (str(exc), user)
            return
    validate(config)
    assert config["scene"] == "thin_shell" and config["simulation"]["dt"] > 0


@FAST
@given(section=_SECTION)
def test_control_sections_are_valid_or_name_the_bad_key(section):
    try:
        options = control_options(section)
    except ConfigError as exc:
        m = _NAMED_KEY.match(str(exc))
        assert m and m.group(1).startswith("control"), str(exc)
        return
    assert options.section is not None


_SEGMENT_KEYS = sorted(SegmentOptions.__dataclass_fields__)


@FAST
@given(section=st.dictionaries(st.one_of(st.sampled_from(_SEGMENT_KEYS), st.text(min_size=1, max_size=5)),
                               _VALUE, max_size=3))
def test_segment_options_are_valid_or_name_the_bad_key(section):
    try:
        SegmentOptions.from_mapping(section)
    except InputError as exc:
        assert any(str(k) in str(exc) for k in section), (str(exc), section)


def test_register_options_refuse_nan():
    from heartsteer.registration import register_options

    with pytest.raises(ConfigError, match="register.band"):
        register_options({"band": float("nan")})


# ----------------------------------------------------------------------------- controller


@pytest.fixture(scope="session")
def tiny_pilot(tmp_path_factory, tiny_shell_config):
    out = tmp_path_factory.mktemp("tiny_pilot") / "pilot.h5"
    code, err = quiet_main(["simulate", "--scene", "thin_shell", "--config", tiny_shell_config,
                            "--duration", "0.1", "--quiet", "--out", out])
    assert code == 0, err
    return out


_EDIT = st.fixed_dictionaries({
    "node": st.integers(0, 24),
    "time": st.sampled_from([0.0, 0.01, 0.03]),
    "offset": st.lists(st.floats(-30.0, 30.0), min_size=3, max_size=3),
    "window": st.sampled_from([0.01, 0.02, 0.05]),
})


@settings(max_examples=max(8, _EXPLORE // 10), deadline=None, derandomize=not _EXPLORE,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(edits=st.lists(_EDIT, min_size=1, max_size=3, unique_by=lambda e: e["node"]))
def test_random_edits_on_the_thin_shell_never_give_nan(tiny_pilot, edits):
    # one more target far out of reach: reported, never an error
    unreachable = {"node": 12, "time": 0.02, "offset": [0.0, 0.0, 5000.0], "window": 0.02}
    edits = [e for e in edits if e["node"] != 12] + [unreachable]
    with scratch() as d:
        (d / "e.yaml").write_text(yaml.safe_dump({"edits": edits}))
        (d / "c.yaml").write_text("control: {max_force: 50.0, retries: {max: 1}}\n")
        code, err = quiet_main(["control", "--pilot", tiny_pilot, "--edits", d / "e.yaml", "--config",
                                d / "c.yaml", "--quiet", "--out", d / "c.h5"])
        assert code == 0, err
        run = hdf5.read(d / "c.h5")
    assert np.isfinite(run.positions).all() and np.isfinite(run.velocities).all()
    assert np.isfinite(run.control_forces).all()
    t = run.targets
    assert len(t) == len(edits) and np.isfinite(t["error_mm"]).all()
    far = t["node"] == 12
    assert not t["reached"][far].any() and (t["error_mm"][far] > 1000.0).all()
