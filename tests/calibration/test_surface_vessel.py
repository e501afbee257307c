"""Issue 24 item 7: surface legs are legs. A surface vessel (GPS throughout, never diving)
calibrates with the whole method — sphere fit, back-stepping on legs run at the surface, the
swing fit on every sample with a GPS course — to the accuracy of a vehicle that dives, scored
against the simulator's true heading (no Prefect, no store)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from calibration.errors import LegDetectionError, ParameterError
from calibration.legs import find_legs, submerged_mask
from calibration.method import calibrate_both
from calibration.simulate import (simulate_fleet_vehicle, simulate_spin_test, simulate_validation_survey,
                                  surface_vessel_truth)

#: The issue's target: validation heading RMS against the true heading [deg].
MAX_TRUTH_HEADING_RMS_DEG = 0.3
#: The paper's back-stepping tolerance on the return-leg step (Table 6) [nT].
PAPER_STEP_NT = 20.0


def heading_rms_against_truth_deg(coefficients, sim) -> float:
    """RMS of the calibrated heading minus the true heading on the trial's under-way samples [deg]."""
    heading = coefficients.heading_deg(sim.trial.mag, sim.trial.roll_deg, sim.trial.pitch_deg, sim.trial.currents)
    err = (heading - sim.true_heading_deg + 180.0) % 360.0 - 180.0
    return float(np.sqrt(np.mean(err[sim.underway] ** 2)))


@pytest.fixture(scope="module")
def vessel():
    sims = simulate_fleet_vehicle("USV-T1", preset="surface", seed=4)
    result = calibrate_both(sims.calibration.trial, sims.out_and_back.trial, sims.validation.trial)
    return sims, result


def test_the_surface_scenario_never_dives_and_has_gps_throughout(vessel):
    sims, _ = vessel
    for sim in (sims.out_and_back, sims.validation):
        assert sim.trial.gps_valid.all() and np.nanmax(sim.trial.depth_m) < 1.0
        assert not submerged_mask(sim.trial).any()


def test_a_surface_vessel_calibrates_with_the_whole_method(vessel):
    sims, result = vessel
    paper, full = result.paper, result.full
    legs = paper.backstep.legs
    assert legs.depth_regime == "surface"
    # The legs are the simulated legs (62° true out, 242° back, then the recovery run on it) and
    # the swing runs on their headings, found at the surface; most of each simulated leg is kept.
    t = sims.out_and_back.trial.time_s
    (_, out0, out1, out_deg), (_, ret0, ret1, ret_deg) = sims.out_and_back.trial.extra["legs"]
    for mask, (t0, t1), heading, end in ((legs.outbound, (out0, out1), out_deg, out1),
                                         (legs.return_, (ret0, ret1), ret_deg, t[-1])):
        runs = [(a, b) for _, a, b, h in sims.out_and_back.trial.extra["swing_runs"] if abs(h - heading) < 1.0]
        inside = np.zeros(t.size, dtype=bool)
        for a, b in [(t0, end)] + runs:
            inside |= (t >= a) & (t <= b)
        assert inside[mask].all()
        assert mask[(t >= t0) & (t <= t1)].mean() > 0.9
    assert paper.backstep.result.converged and abs(paper.backstep.result.final_step_nT) < PAPER_STEP_NT
    # The swing fit takes every sample of straight running with a course: the legs' too.
    assert paper.swing.fitted_terms == ("A", "B", "C", "D", "E")
    assert paper.swing.n_samples > legs.outbound.sum() + legs.return_.sum()
    # The compass is mounted 1.5° off the hull's axis: A holds it with the declination.
    declination = float(np.mean(sims.out_and_back.declination_deg))
    assert np.degrees(paper.swing.terms["A"]) == pytest.approx(declination - 1.5, abs=0.2)
    paper_deg = heading_rms_against_truth_deg(paper.coefficients, sims.validation)
    full_deg = heading_rms_against_truth_deg(full.coefficients, sims.validation)
    print(f"surface vessel: validation heading RMS against truth: paper {paper_deg:.3f} deg, full {full_deg:.3f} deg; "
          f"against GPS course {paper.validation.heading_rms_deg:.3f} / {full.validation.heading_rms_deg:.3f} deg; "
          f"legs {legs.outbound.sum()} + {legs.return_.sum()} samples at the surface, final step "
          f"{paper.backstep.result.final_step_nT:.2f} nT, validation step {paper.validation.step_nT:.2f} nT")
    assert paper_deg < MAX_TRUTH_HEADING_RMS_DEG and full_deg < MAX_TRUTH_HEADING_RMS_DEG
    assert abs(paper.validation.step_nT) < PAPER_STEP_NT
    assert paper.passed and result.passed, [g.message for g in result.gates if not g.passed]


def _without_depth(trial, seed: int):
    """A USV without a depth sensor."""
    return replace(trial, depth_m=np.full(trial.n_samples, np.nan))


def _depth_from_gps_altitude(trial, seed: int):
    """A boat's "depth" read from its GPS altitude (``-relative_alt``): metres of noise about 0."""
    rng = np.random.default_rng(seed)
    return replace(trial, depth_m=3.0 * rng.standard_normal(trial.n_samples))


@pytest.mark.parametrize("depth_of", [_without_depth, _depth_from_gps_altitude], ids=["no depth", "gps altitude"])
def test_a_fix_means_the_surface_whatever_the_depth_column_says(vessel, depth_of):
    sims, result = vessel
    run, val = depth_of(sims.out_and_back.trial, 11), depth_of(sims.validation.trial, 12)
    assert not submerged_mask(run).any()
    again = calibrate_both(sims.calibration.trial, run, val)
    assert again.paper.backstep.legs.depth_regime == "surface"
    np.testing.assert_array_equal(again.paper.backstep.legs.outbound, result.paper.backstep.legs.outbound)
    assert again.paper.swing.n_samples == result.paper.swing.n_samples
    assert heading_rms_against_truth_deg(again.paper.coefficients, sims.validation) == pytest.approx(
        heading_rms_against_truth_deg(result.paper.coefficients, sims.validation), abs=1e-9)
    assert again.passed


def test_legs_are_taken_in_one_depth_regime_the_longer(vessel):
    """An AUV's out-and-back keeps its submerged legs (its surface swing runs on the same
    headings are not mixed in); the surface vessel's are at the surface."""
    sims, _ = vessel
    auv = simulate_fleet_vehicle("AUV-T1", seed=4).out_and_back
    legs = find_legs(auv.trial, np.radians(auv.true_heading_deg))
    assert legs.depth_regime == "submerged"
    assert np.all(auv.trial.depth_m[legs.outbound | legs.return_] > 1.0)
    usv = find_legs(sims.out_and_back.trial, np.radians(sims.out_and_back.true_heading_deg))
    assert usv.depth_regime == "surface"
    # The surface legs include the swing runs on the legs' headings (the same regime and course).
    first_swing = sims.out_and_back.trial.extra["swing_runs"][0]
    t = sims.out_and_back.trial.time_s
    assert usv.outbound[(t > first_swing[1] + 25.0) & (t < first_swing[2] - 25.0)].all()


def test_no_legs_is_refused_naming_the_regimes(vessel):
    sims, _ = vessel
    spin = simulate_spin_test(surface_vessel_truth(), None, duration_s=600.0)
    with pytest.raises(LegDetectionError, match="steady running at the surface near .* none on the reciprocal"):
        find_legs(spin.trial, np.radians(spin.true_heading_deg))
    start = sims.out_and_back.trial.select(slice(0, 1000))  # 100 s
    with pytest.raises(LegDetectionError, match=r"has only 0 s of steady submerged running and \d+ s at the surface"):
        find_legs(start, np.radians(sims.out_and_back.true_heading_deg[:1000]))


def test_the_survey_pair_depth_is_checked():
    with pytest.raises(ParameterError, match="pair_depth must be 'submerged' or 'surface', got 'deep'"):
        simulate_validation_survey(surface_vessel_truth(), pair_depth="deep")
