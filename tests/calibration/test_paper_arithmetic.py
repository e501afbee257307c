"""The paper's own numbers (docs/method.md §4-7): corrections reproduce Tables 3 and 5 / eq. 30."""

import numpy as np
import pytest

from calibration.backstep import horizontal_scale_correction, vertical_bias_level
from calibration.errors import CalibrationError
from calibration.reference import reference_field


def test_correction_1_reproduces_table_3_scales():
    # eq. 26 scales, Hh measured 27999 against the reference 27451 (eq. 27).
    new = horizontal_scale_correction([0.19556, 0.09001, 0.16142], 27999.0, 27451.0)
    assert new[0] == pytest.approx(0.19947, abs=5e-5)
    assert new[1] == pytest.approx(0.09181, abs=5e-5)
    assert new[2] == 0.16142  # sz untouched by correction 1


def test_correction_3_reproduces_eq_30_bias():
    # ((5362 − bz)/0.20642)² + 27450² = 48752²  →  bz = −2955 (eq. 30, Table 5)
    bz = vertical_bias_level(5362.0, 0.20642, 27450.0, 48752.0)
    assert bz == pytest.approx(-2955.0, abs=1.0)


def test_correction_3_refuses_impossible_reference():
    with pytest.raises(CalibrationError, match="exceed"):
        vertical_bias_level(5362.0, 0.2, 50000.0, 48752.0)


def test_reference_matches_spec_document_site():
    ref = reference_field(36.61, 49.79, "2021-06-01")
    # docs/coefficient-document.md example values (IGRF-14 at the run's mid-point).
    assert ref.north_nT == pytest.approx(27338, abs=1)
    assert ref.east_nT == pytest.approx(2502, abs=2)
    assert ref.down_nT == pytest.approx(40289, abs=1)
    assert ref.total_nT == pytest.approx(48752, abs=1)
    assert ref.declination_deg == pytest.approx(5.23, abs=0.01)
    assert ref.inclination_deg == pytest.approx(55.73, abs=0.01)


def test_reference_at_spin_site_close_to_eq_25():
    # eq. 25: Hh = 27473, Hz = 40247, H0 = 48730 nT near 36.57 N, 49.74 E in 2021. IGRF-14 gives
    # 27474.1, 40246.2 and 48729.7 nT there: the paper's field to about 1 nT (its figures are
    # rounded to 1 nT), so 2 nT is the tolerance — a wrong site, date or component is tens off.
    ref = reference_field(36.57, 49.74, "2021-06-01")
    assert ref.horizontal_nT == pytest.approx(27473, abs=2)
    assert ref.down_nT == pytest.approx(40247, abs=2)
    assert ref.total_nT == pytest.approx(48730, abs=2)
