"""Simulated logs in a physical unit for tests about units: ingest checks a log's median |H|
against the earth's field (issue 24), so a fleet vehicle's counts declared as mG would be refused.

:func:`in_units` scales a simulated trial's readings so that their median |H| is the IGRF
total at its site in the units asked for (a sensor reading the earth's field in nT, uT, mG, G).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from calibration.reference import reference_for_trial
from calibration.simulate import write_trial_csv
from storage.units import parse_units


def factor_to(trial, units: str) -> float:
    """The factor that puts ``trial``'s median |H| at the IGRF total at its site in ``units`` [-]."""
    unit = parse_units(units)
    field = reference_for_trial(trial).total_nT / unit.nT_per_unit
    return field / float(np.median(np.linalg.norm(trial.mag, axis=1)))


def in_units(trial, units: str, factor: float | None = None):
    """``trial`` (a TrialData in counts) with mag_* scaled into the physical ``units`` (by
    ``factor``, default :func:`factor_to`: give one factor to every trial of a set)."""
    k = factor_to(trial, units) if factor is None else factor
    return dataclasses.replace(trial, mag=trial.mag * k, units=str(parse_units(units)))


def write_in_units(path, trial, units: str, factor: float | None = None):
    """Write :func:`in_units` of ``trial`` as a docs/trial-log.md CSV at ``path``; return the path."""
    write_trial_csv(path, in_units(trial, units, factor))
    return path
