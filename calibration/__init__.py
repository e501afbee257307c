"""Magnetometer calibration numerics for vehicles that cannot be rotated freely.

The method of Nourmohammadi & Sabet (2022), restated in ``docs/method.md``: a spherical fit on a
limited spin test, back-stepping corrections on an out-and-back run, and a swinging fit of the
remaining heading error against GPS course.

This package imports numpy, scipy and ppigrf only: no files beyond plain CSV, no database, no
orchestration, so a vehicle's companion computer or a notebook can use it alone.
"""

from calibration.errors import (
    CalibrationError,
    InsufficientExcitationError,
    NonRealFitError,
    ReferenceDateError,
    LegDetectionError,
    SwingReferenceError,
    ParameterError,
)
from calibration.trial import TrialData, TRIAL_COLUMNS, REQUIRED_COLUMNS, TRIAL_KINDS

__all__ = [
    "CalibrationError",
    "InsufficientExcitationError",
    "NonRealFitError",
    "ReferenceDateError",
    "LegDetectionError",
    "SwingReferenceError",
    "ParameterError",
    "TrialData",
    "TRIAL_COLUMNS",
    "REQUIRED_COLUMNS",
    "TRIAL_KINDS",
]
