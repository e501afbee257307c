"""The run report's thruster-current section and figure (issue 16)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from reports import current_comp as C
from reports import run_report as R


@pytest.fixture(scope="module")
def thruster_run():
    from calibration.method import calibrate_both
    from calibration.simulate import simulate_fleet_vehicle
    sims = simulate_fleet_vehicle("AUV-T", preset="thruster", rate_hz=5.0)
    trials = {"calibration": sims.calibration.trial, "out_and_back": sims.out_and_back.trial,
              "validation": sims.validation.trial}
    result = calibrate_both(*trials.values())
    return R.run_record_from_result(result, trials, vehicle_id="AUV-T"), trials, sims


def test_section_lists_the_estimated_channel_with_m_and_sigma(thruster_run):
    record, trials, sims = thruster_run
    html = R.run_report_html(record, trials)
    i = html.index('<section id="currents">')
    section = html[i:html.index("</section>", i)]
    text = re.sub(r"<[^>]+>", " ", section)
    assert "channels estimated" in text and "current_a" in text
    # mₖ in the body frame against the simulator's truth (55, −40, 120) nT/A.
    rows = [re.findall(r"<td[^>]*>(.*?)</td>", r) for r in re.findall(r"<tr[^>]*>(.*?)</tr>", section, re.S)]
    (cells,) = [r for r in rows if len(r) == 4 and r[0] == "current_a"]
    got = [float(part.split("±")[0].replace("−", "-")) for part in cells[3].split(",")]
    np.testing.assert_allclose(got, [55.0, -40.0, 120.0], atol=1.5)
    assert 'data-figure="current_residual"' in section


def test_figure_shows_the_residual_slope_removed(thruster_run):
    record, trials, _ = thruster_run
    view = R.RunView(record)
    rec = C.current_record(view)
    assert rec.model == "full" and rec.estimated == ("current_a",)
    series = C.residuals_against_current(trials["validation"], rec.coefficients)
    i = series["currents"]["current_a"]
    before = np.polyfit(i, series["before"], 1)[0]
    after = np.polyfit(i, series["after"], 1)[0]
    assert abs(before) > 50.0 and abs(after) < 2.0  # nT per A
    assert R.run_figures(record, trials)["current_residual"][:8] == b"\x89PNG\r\n\x1a\n"


def test_run_without_currents_has_no_current_section():
    from calibration.method import calibrate_both
    from calibration.simulate import simulate_fleet_vehicle
    sims = simulate_fleet_vehicle("AUV-P", rate_hz=5.0)
    trials = {"calibration": sims.calibration.trial, "out_and_back": sims.out_and_back.trial,
              "validation": sims.validation.trial}
    record = R.run_record_from_result(calibrate_both(*trials.values()), trials, vehicle_id="AUV-P")
    html = R.run_report_html(record, trials)
    assert 'id="currents"' not in html and "current_residual" not in R.run_figures(record, trials)


def test_left_out_channel_is_named_with_its_reason(thruster_run):
    from dataclasses import replace
    from calibration.method import calibrate_both
    _, trials, _ = thruster_run
    flat = {"current_a": np.full(trials["out_and_back"].n_samples, 4.0)}
    t2 = dict(trials, calibration=replace(trials["calibration"], currents={}),
              out_and_back=replace(trials["out_and_back"], currents=flat))
    record = R.run_record_from_result(calibrate_both(*t2.values()), t2, vehicle_id="AUV-T")
    html = R.run_report_html(record, t2)
    i = html.index('<section id="currents">')
    text = re.sub(r"<[^>]+>", " ", html[i:html.index("</section>", i)])
    assert "channels estimated  none" in re.sub(r"\s+", " ", text).replace("estimated none", "estimated  none")
    assert "current_a not estimated" in text and "0.5 A" in text
