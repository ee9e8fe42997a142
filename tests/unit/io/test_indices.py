"""indices.csv round trip, and the §12 rows it holds: the same columns for any clinical block."""

import pytest

from heartsteer.clinical import indices_row
from heartsteer.errors import InputError
from heartsteer.io import indices


def test_round_trip(tmp_path):
    rows = [{"patient": "a", "lv_ef_percent": 55.123456789012345, "lv_ed_frame": 0, "rv_mass_g": None},
            {"patient": "b", "lv_ef_percent": float("nan"), "lv_ed_frame": 3, "rv_mass_g": 40.5}]
    path = indices.write(tmp_path / "indices.csv", rows)
    back = indices.read(path)
    assert back[0] == rows[0]
    assert back[1] == {"patient": "b", "lv_ef_percent": None, "lv_ed_frame": 3, "rv_mass_g": 40.5}
    with pytest.raises(InputError):
        indices.write(tmp_path / "bad.csv", [{"a": 1}, {"b": 2}])


def test_rows_have_the_section_12_columns():
    empty = indices_row({})
    full = indices_row({"lv": {"edv_ml": 100.0}, "pilot": {"rv": {"ef_percent": 50.0}}, "twist_deg": 5.0,
                        "strain_percent": {"aha": {"4": {"radial": 30.0}}}})
    assert list(empty) == list(full)
    assert full["lv_edv_ml"] == 100.0 and full["pilot_rv_ef_percent"] == 50.0 and full["twist_deg"] == 5.0
    assert full["strain_percent_aha_4_radial"] == 30.0 and full["images_lv_ef_percent"] is None
    assert "thickness_mm_aha_17_thickening_percent" in full and "torsion_deg_per_cm" in full


def test_heartsteer_indices_gathers_rows_and_refuses_other_columns(tmp_path, capsys):
    from heartsteer.cli.main import main

    a = indices.write(tmp_path / "a.csv", [{"patient": "a", "lv_ef_percent": 55.0}])
    b = indices.write(tmp_path / "b.csv", [{"patient": "b", "lv_ef_percent": None}])
    out = tmp_path / "all" / "indices.csv"
    assert main(["indices", str(a), str(b), "--out", str(out)]) == 0
    assert indices.read(out) == [{"patient": "a", "lv_ef_percent": 55.0}, {"patient": "b", "lv_ef_percent": None}]
    c = indices.write(tmp_path / "c.csv", [{"patient": "c", "rv_ef_percent": 50.0}])
    capsys.readouterr()
    assert main(["indices", str(a), str(c), "--out", str(tmp_path / "bad.csv")]) == 2
    err = capsys.readouterr().err
    assert "c.csv" in err and "columns" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bad.csv").exists()
