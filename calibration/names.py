"""Names declared once: the trial kinds (docs/trial-log.md), the calibration models and levels.

``StrEnum`` members are plain strings too (``TrialKind.MISSION == "mission"``), so they go into
JSON, SQL parameters and f-strings as their values. Standard library only, so that a read-only
command or a schema module can import it without numpy.
"""

from __future__ import annotations

from enum import StrEnum


class TrialKind(StrEnum):
    """Trial kinds of docs/trial-log.md."""

    CALIBRATION = "calibration"
    OUT_AND_BACK = "out_and_back"
    VALIDATION = "validation"
    MISSION = "mission"


#: Trial kinds of docs/trial-log.md, as plain strings (for choices and Literal types).
TRIAL_KINDS = tuple(k.value for k in TrialKind)
#: The kinds a calibration uses (missions are drift-checked, not calibrated on).
CALIBRATION_KINDS = (TrialKind.CALIBRATION.value, TrialKind.OUT_AND_BACK.value, TrialKind.VALIDATION.value)


class ModelName(StrEnum):
    """The calibration models: the paper's axis-aligned one and the joint ``full`` one (issue 8)."""

    AXIS_ALIGNED = "axis-aligned"
    FULL = "full"


AXIS_ALIGNED = ModelName.AXIS_ALIGNED
FULL = ModelName.FULL
#: Every model, as plain strings.
MODELS = tuple(m.value for m in ModelName)
#: The heading correction terms A..E of the swing fit (docs/method.md, eq. 31), as ``swing_rad`` keys.
SWING_TERMS = ("A", "B", "C", "D", "E")


class LevelName(StrEnum):
    """The calibration levels, in order (issue 17; :mod:`calibration.levels` says what each runs):
    the spin test only, plus the out-and-back corrections, plus the swinging fit (the whole method)."""

    SPIN = "spin"
    BACKSTEP = "backstep"
    SWING = "swing"


#: The calibration levels, in order, as plain strings: ``magcal calibrate --level``, ``magcal
#: min-level --set``, the API's calibrate and min-level all take these.
LEVELS = tuple(level.value for level in LevelName)
