"""Bland-Altman statistics of known pairs."""

import numpy as np
import pytest

from heartsteer.report.clinical import agreement


def test_agreement_of_known_pairs():
    ref = np.array([50.0, 55.0, 60.0, 65.0, 70.0])
    model = ref + np.array([1.0, 3.0, 2.0, 2.0, 2.0])
    st = agreement(model, ref)
    d = model - ref
    assert st["n"] == 5 and st["bias"] == pytest.approx(2.0)
    assert st["loa_high"] - st["bias"] == pytest.approx(1.96 * d.std(ddof=1))
    assert st["r"] == pytest.approx(np.corrcoef(model, ref)[0, 1])
    # missing values are left out; two points give no r
    assert agreement([1.0, np.nan, 3.0], [1.5, 2.0, 2.5])["n"] == 2
    assert agreement([1.0, 3.0], [1.5, 2.5])["r"] is None
