"""ControlOptions: nested as control: is, the image overrides, the section round trip."""

from __future__ import annotations

import pytest

from heartsteer.control.options import CONTROL_SCHEMA, ControlOptions, ImageOptions, control_options
from heartsteer.errors import ConfigError


def test_options_nest_as_the_yaml_does():
    o = control_options({"seek_angle": {"max_deg": 60.0}, "spread": {"radius": 3.0}, "retries": {"max": 1}})
    assert o.seek_angle.max_deg == 60.0 and o.spread.radius == 3.0 and o.spread.enabled is True
    assert o.retries.max == 1 and o.window.min_steps == 10 and o.step == "exact"
    assert set(CONTROL_SCHEMA["properties"]) == set(o.section)
    assert control_options(o.section) == o


def test_image_settings_replace_the_general_ones_of_the_same_name():
    o = control_options({"image": {"retries": 2, "max_deviation": 0.03}, "retries": {"angle_increase_deg": 10.0}})
    img = o.for_image_targets()
    assert (img.max_deviation, img.step, img.response, img.reprobe_tolerance) == (0.03, "predict", "diagonal", 0.5)
    assert (img.reuse_response, img.max_pilot_deviation, img.store) == (True, 15.0, "samples")
    assert img.retries.max == 2 and img.retries.angle_increase_deg == 10.0
    assert img.image == o.image and img.window == o.window
    # what the image section does not name stays as configured
    assert img.replace(**{k: getattr(o, k) for k in ("max_deviation", "step", "response", "reprobe_tolerance",
                                                    "reuse_response", "max_pilot_deviation", "store", "retries")}) == o
    assert set(ImageOptions.__dataclass_fields__) - set(ControlOptions.__dataclass_fields__) == {"anchor_clearance"}


def test_errors_name_the_nested_key():
    with pytest.raises(ConfigError, match=r"^config key control\.seek_angle\.max_deg: 270 is greater than the max"):
        control_options({"seek_angle": {"max_deg": 270}})
    with pytest.raises(ConfigError, match=r"^config key control\.image\.strore: unknown key$"):
        control_options({"image": {"strore": "samples"}})
    with pytest.raises(TypeError, match="unknown control options: seek_max_deg"):
        control_options({}, seek_max_deg=10.0)
