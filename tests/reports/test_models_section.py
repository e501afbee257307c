"""The run report's side-by-side section of the two models (issue 8)."""

from __future__ import annotations

import re

import numpy as np

from reports import run_report as R


def test_side_by_side_section_renders(both_run):
    both, run, _, html = both_run
    assert both.chosen == "full"
    assert 'id="models"' in html and "Models side by side" in html
    assert "full ★ chosen" in html
    assert "predicted heading σ" in html and "Full model coefficients" in html
    assert "bias under way" in html and "water current" in html and "GPS delay" in html
    assert "Full model gates" in html and "full_predicted_heading_sigma" in html
    assert 'data-figure="model_comparison"' in html
    # The paper's figures still draw the paper's coefficients, not the published full model's.
    view = R.RunView(run)
    np.testing.assert_allclose(view.final_coefficients[0], both.paper.coefficients.bias)
    assert view.swing_terms == {k: both.paper.coefficients.swing_rad[k] for k in R.SWING_TERMS}


def test_model_heading_errors_match_the_choice(both_run):
    both, run, trials, _ = both_run
    series = R.model_heading_errors(R.RunView(run), trials["validation"])
    for name in ("axis-aligned", "full"):
        psi, err = series[name]
        assert psi.shape == err.shape and err.size > 100
        # The same errors the choice was made on.
        assert abs(np.sqrt(np.mean(err**2)) - both.choice.metrics[name].heading_rms_deg) < 1e-9
    assert R.fig_model_comparison(R.RunView(run), trials["validation"])[:8] == b"\x89PNG\r\n\x1a\n"


def test_refused_full_fit_and_runs_without_it(steel_run, both_run):
    _, run, trials, _ = both_run
    _, _, html = steel_run
    assert 'id="models"' not in html and "model_comparison" not in html
    full_inputs = next(s["inputs"] for s in run["steps"] if s["step"] == "full_fit")
    steps = [dict(s) for s in run["steps"] if s["step"] != "full_fit"]
    steps.append({"step": "full_fit", "inputs": full_inputs, "outputs": {"error": "CalibrationError: singular W"}})
    choice = next(s for s in steps if s["step"] == "choose_model")
    choice["outputs"] = {"chosen": "axis-aligned", "reason": "the full fit was refused (singular W)", "models": "both",
                         "full_error": "CalibrationError: singular W"}
    refused = R.run_report_html(dict(run, steps=steps), trials)
    assert "The full fit was refused" in refused and "singular W" in refused
    assert "Calibration refused" not in refused
    assert 'data-figure="model_comparison"' not in refused
    assert len(re.findall(r'data-figure="', refused)) == len(R.FIGURE_NAMES)
