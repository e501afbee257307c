"""A simulated whole-mission log: spin test, transit, out-and-back run and survey legs in one log.

Real vehicles log the spin test, the run and the survey in one file (issue 24, item 6); this
composes the simulator's trials (:mod:`calibration.simulate`) end to end on one clock, each
starting one sample after the previous one ends, and keeps the true edges of each part, so that
:func:`calibration.segments.find_segments` can be scored against the truth.

The parts, in order:

1. the spin test (:func:`calibration.simulate.simulate_spin_test`), at rest at the site;
2. a transit: one straight surface run on ``transit_heading_deg`` (a single-heading
   :func:`calibration.simulate.simulate_validation_survey` without its pair);
3. the out-and-back run (:func:`calibration.simulate.simulate_out_and_back`), its surface swing
   (8 headings, 60-90 s runs) first;
4. survey legs on several headings (:func:`calibration.simulate.simulate_validation_survey`
   without its pair).

Each part restarts at the site (the simulator's runs all start there): the logged track jumps
between parts, the attitude and heading do not carry over. The detection works from the yaw
rate and attitude, which these joins do not disturb beyond a sample.

May import: numpy, calibration.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from calibration.errors import check_positive
from calibration.simulate import (SimulatedTrial, TrialSettings, VehicleTruth, simulate_out_and_back,
                                  simulate_spin_test, simulate_validation_survey)
from calibration.trial import TrialData

#: Headings of the simulated survey legs [deg].
SURVEY_HEADINGS_DEG = (0.0, 90.0, 180.0, 270.0, 45.0, 225.0)


@dataclass(frozen=True)
class TrueWindow:
    """One part of a simulated mission: its kind and true edges [s since the epoch]."""

    kind: str  # "calibration", "transit", "out_and_back", "validation"
    start_s: float
    end_s: float


@dataclass(frozen=True, eq=False)
class SimulatedMission:
    """A whole-mission log and its truth.

    trial : TrialData — the log (kind ``mission``)
    parts : the simulated trials composed, in order
    windows : the true windows, each part from its first to its last sample (a part's last
        straight run — the simulator's final surfacing — continues its last leg on the same
        heading: no log could tell them apart)
    """

    trial: TrialData
    parts: tuple[SimulatedTrial, ...]
    windows: tuple[TrueWindow, ...]

    def window(self, kind: str) -> TrueWindow:
        return next(w for w in self.windows if w.kind == kind)


def _concatenate(trials: list[TrialData]) -> TrialData:
    """One log of consecutive trials (arrays joined, kind ``mission``)."""
    columns = {}
    for name in trials[0].to_columns():
        columns[name] = np.concatenate([np.asarray(t.to_columns()[name]) for t in trials])
    return TrialData.from_columns(columns, units=trials[0].units, kind="mission", trial_id="mission")


def simulate_whole_mission(truth: VehicleTruth, settings: TrialSettings | None = None, *,
                           t0_s: float | None = None, spin_s: float = 600.0, transit_s: float = 300.0,
                           transit_heading_deg: float = 200.0, leg_length_m: float = 3000.0,
                           oab_heading_deg: float = 62.0, speed_mps: float = 2.0, survey_leg_s: float = 150.0,
                           survey_headings_deg=SURVEY_HEADINGS_DEG) -> SimulatedMission:
    """A whole mission in one log: spin test, transit, out-and-back run, survey legs.

    Parameters
    ----------
    truth : VehicleTruth
    settings : TrialSettings, optional — default ``TrialSettings()``
    t0_s : first sample [s since the epoch]; default 07:00 UTC on ``settings.start_date``
    spin_s : duration of the spin test [s]
    transit_s : duration of the transit run [s]
    transit_heading_deg : its heading [deg]
    leg_length_m : length of each out-and-back leg [m]
    oab_heading_deg : outbound heading [deg]
    speed_mps : speed through water of the out-and-back run [m s⁻¹]
    survey_leg_s : duration of each survey leg [s]
    survey_headings_deg : headings of the survey legs [deg]
    """
    settings = TrialSettings() if settings is None else settings
    check_positive("spin_s", spin_s)
    check_positive("transit_s", transit_s)
    step = 1.0 / settings.rate_hz
    t = settings.start_epoch_s + 7 * 3600.0 if t0_s is None else float(t0_s)
    spin = simulate_spin_test(truth, settings, duration_s=spin_s, t0_s=t)
    t = float(spin.trial.time_s[-1]) + step
    transit = simulate_validation_survey(truth, settings, headings_deg=[transit_heading_deg], leg_s=transit_s,
                                         submerged_every=0, pair_leg_s=0.0, t0_s=t)
    t = float(transit.trial.time_s[-1]) + step
    oab = simulate_out_and_back(truth, settings, leg_length_m=leg_length_m, heading_deg=oab_heading_deg,
                                speed_mps=speed_mps, dive_s=400.0, surface_s=40.0, swing_headings=8,
                                swing_run_s=(60.0, 90.0), t0_s=t)
    t = float(oab.trial.time_s[-1]) + step
    survey = simulate_validation_survey(truth, settings, headings_deg=list(survey_headings_deg), leg_s=survey_leg_s,
                                        submerged_every=0, pair_leg_s=0.0, t0_s=t)
    parts = (spin, transit, oab, survey)
    windows = tuple(TrueWindow(kind, float(p.trial.time_s[0]), float(p.trial.time_s[-1]))
                    for kind, p in zip(("calibration", "transit", "out_and_back", "validation"), parts))
    trial = _concatenate([p.trial for p in parts])
    trial = replace(trial, extra={"windows": [(w.kind, w.start_s, w.end_s) for w in windows]})
    return SimulatedMission(trial, parts, windows)


__all__ = ["SimulatedMission", "TrueWindow", "simulate_whole_mission", "SURVEY_HEADINGS_DEG"]
