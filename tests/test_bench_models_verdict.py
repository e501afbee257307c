"""bench models' verdict: "beats all" only when every other row ran (issue 19, item 13)."""

from __future__ import annotations

import pytest

from bench.bench_models import verdict_of


def _rows(full, paper, twostep=None, ellipsoid=None, missing="not installed"):
    rows = {"full": {"heading_rms_deg": full}, "paper": {"heading_rms_deg": paper}}
    for name, value in (("magyc TWOSTEP", twostep), ("magyc ellipsoid", ellipsoid)):
        rows[name] = {"heading_rms_deg": value} if value is not None else {"error": missing}
    return rows


def test_beats_all_when_every_row_ran_and_full_is_best():
    v = verdict_of(_rows(0.15, 1.74, twostep=0.19, ellipsoid=0.76))
    assert v["full_beats_all"] is True and v["full_vs_best_other"] == "beats"
    assert v["best_other"] == "magyc TWOSTEP" and v["missing"] == []
    assert v["factor_vs_best_other"] == pytest.approx(0.19 / 0.15)
    assert v["factor_vs_paper"] == pytest.approx(1.74 / 0.15)


def test_without_magyc_beats_all_is_not_determined():
    # Better than the paper's row alone is not "better than all": magyc's rows did not run.
    v = verdict_of(_rows(0.15, 1.74))
    assert v["full_beats_all"] is None and v["full_vs_best_other"] == "beats"
    assert v["compared_with"] == ["paper"] and v["missing"] == ["magyc TWOSTEP", "magyc ellipsoid"]


def test_a_tie_within_one_percent_is_not_a_win():
    v = verdict_of(_rows(0.0740, 0.0740, twostep=0.0741, ellipsoid=0.0739))
    assert v["full_vs_best_other"] == "ties" and v["full_beats_all"] is False


def test_worse_than_one_row_loses():
    v = verdict_of(_rows(0.20, 1.74, twostep=0.15, ellipsoid=0.76))
    assert v["full_vs_best_other"] == "loses" and v["full_beats_all"] is False and v["best_other"] == "magyc TWOSTEP"
