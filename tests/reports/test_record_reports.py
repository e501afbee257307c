"""Issue 14 item 4: reports compute through calibration's own functions, from the typed record."""

from __future__ import annotations

import numpy as np

from calibration.coefficients import CoefficientSet
from calibration.frames import heading_mag_rad
from calibration.sphere import calibrated_field
from calibration.swing import reference_heading_rad, surface_running_mask
import reports.run_report as R


def test_report_headings_are_the_coefficient_sets_own(steel_run):
    """The heading the report draws after the swing fit is CoefficientSet.heading_deg (eq. 18, 7-8,
    31) of the run's final coefficients, sample for sample."""
    run, trials, _ = steel_run
    view = R.RunView(run)
    (b, s), terms = view.final_coefficients, view.swing_terms
    trial = trials["out_and_back"]
    series = R.TrialSeries(trial, {"final": (b, s)}, terms=terms, gps_delay_s=view.gps_delay_s)
    h = series.heading
    coefficients = CoefficientSet(tuple(b), tuple(s), dict(terms), "axis-aligned", None, view.gps_delay_s)
    used = np.flatnonzero(surface_running_mask(trial) & np.isfinite(reference_heading_rad(trial, view.gps_delay_s)))
    k = R.P.stride_indices(used.size, R.P.MAX_SCATTER_POINTS)
    sel = used[k]
    expected = coefficients.heading_deg(trial.mag[sel], trial.roll_deg[sel], trial.pitch_deg[sel])
    np.testing.assert_allclose(h["psi_used"], expected, rtol=0, atol=1e-9)
    psi_mag = np.degrees(heading_mag_rad(calibrated_field(trial.mag[sel], b, s), np.radians(trial.roll_deg[sel]),
                                         np.radians(trial.pitch_deg[sel])))
    np.testing.assert_allclose(h["psi_mag_used"], psi_mag, rtol=0, atol=1e-9)


def test_the_report_reads_the_runs_own_settings(steel_run):
    run, _, _ = steel_run
    settings = dict(run["parameters"]["settings"], min_excitation=0.25, tolerance_nT=12.0)
    view = R.RunView(dict(run, parameters=dict(run["parameters"], settings=settings)))
    sphere = next(s for s in run["steps"] if s["step"] == "sphere_fit")
    assert view.min_excitation == sphere["inputs"]["min_excitation"] == 0.15  # the sphere step's own input
    steps = [s for s in run["steps"] if s["step"] != "sphere_fit"]
    view = R.RunView(dict(run, steps=steps, parameters=dict(run["parameters"], settings=settings)))
    assert view.min_excitation == 0.25  # without it, the run's settings, not a default


def test_pipelines_reports_never_import_services(tmp_path):
    """The demo writes its reports through fleet.report_pages, not through the CLI."""
    import subprocess
    import sys

    from storage.store import Store
    store = Store.open(tmp_path)
    run_id = store.runs.create("AUV-05", inputs={"trials": {}}, parameters={})
    store.runs.finish(run_id, "failed", metrics={"failed_step": "sphere_fit"}, gates=[], error="sphere_fit: crashed")
    code = ("import sys; from storage.store import Store; from pipelines.demo import write_reports; "
            f"s = Store.open({str(tmp_path)!r}); print(len(write_reports(s.home, s))); "
            "print(sorted(m for m in sys.modules if m == 'services' or m.startswith('services.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[0] == "3" and out[1] == "[]"  # the run's, the fleet's and AUV-05's reports; no services module
    assert "sphere_fit: crashed" in (tmp_path / "reports" / f"run-AUV-05-{run_id}.html").read_text()
