"""Structured reasons: why a gate passed or failed, why a step refused the data, why a drift
check is flagged — ``{code, message, value, limit}`` with a stable ``code``.

Verdicts, filters and reports read the ``code`` (and the numbers), never the ``message``: the
message is for people and may be reworded freely. Reasons recorded before codes existed (plain
strings, gate records with ``threshold`` and ``reason``) are read through
:func:`upgrade_reason` and :func:`upgrade_gate` only, which give them the code ``legacy``.

May import: the standard library (this module is imported by calibration.errors).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum


class ReasonCode(StrEnum):
    """Every stable reason code. Gate codes are the gates' names (``full_outliers`` is one code
    for the per-block gates ``full_outliers_<block>``)."""

    # quality gates (calibration/gates.py)
    SPHERE_RESIDUAL = "sphere_residual"
    BACKSTEP_CONVERGED = "backstep_converged"
    BACKSTEP_PLAUSIBLE = "backstep_plausible"
    SWING_RESIDUAL = "swing_residual"
    VALIDATION_TRIAL = "validation_trial"
    VALIDATION_HEADING_RMS = "validation_heading_rms"
    VALIDATION_HEADING_MAX = "validation_heading_max"
    VALIDATION_TOTAL_RMS = "validation_total_rms"
    VALIDATION_STEP = "validation_step"
    FULL_FIT_CONVERGED = "full_fit_converged"
    FULL_OUTLIERS = "full_outliers"
    FULL_PREDICTED_HEADING_SIGMA = "full_predicted_heading_sigma"
    # the back-stepping's own findings (calibration/backstep.py)
    BACKSTEP_NOT_CONVERGED = "backstep_not_converged"
    BACKSTEP_IMPLAUSIBLE_SX = "backstep_implausible_sx"
    BACKSTEP_IMPLAUSIBLE_SY = "backstep_implausible_sy"
    BACKSTEP_IMPLAUSIBLE_SZ = "backstep_implausible_sz"
    BACKSTEP_IMPLAUSIBLE_BZ = "backstep_implausible_bz"
    # refusals of a step (calibration/errors.py: each exception type's ``code``)
    CALIBRATION_REFUSED = "calibration_refused"
    PARAMETER_OUT_OF_RANGE = "parameter_out_of_range"
    REFERENCE_DATE_OUT_OF_RANGE = "reference_date_out_of_range"
    SPHERE_FIT_NOT_REAL = "sphere_fit_not_real"
    INSUFFICIENT_EXCITATION = "insufficient_excitation"
    LEGS_NOT_FOUND = "legs_not_found"
    SWING_REFERENCE_TOO_SHORT = "swing_reference_too_short"
    UNKNOWN_MODEL = "unknown_model"
    MISSING_CURRENT_CHANNEL = "missing_current_channel"
    # drift checks (pipelines/drift.py)
    DRIFT_HEADING_RMS = "drift_heading_rms"
    DRIFT_TOTAL_RMS = "drift_total_rms"
    DRIFT_NO_HEADING_CHECK = "drift_no_heading_check"
    # the spin level's gates (calibration/levels.py; its sphere residual gate is SPHERE_RESIDUAL)
    AXES_DETERMINED = "axes_determined"
    PREDICTED_HEADING_SIGMA = "predicted_heading_sigma"
    # publication (issue 17): kept as a candidate by the champion/challenger comparison
    CHAMPION_CHALLENGER = "champion_challenger"
    # publication (issue 17): the version in service changed between the comparison and the store
    CHAMPION_CHANGED = "champion_changed"
    # drift checks of a mission logged by another magnetometer (pipelines/drift.py, issue 17)
    SENSOR_SWAPPED = "sensor_swapped"
    # a reason recorded before codes existed
    LEGACY = "legacy"


def _number(value) -> float | None:
    """A finite float, else None (NaN and inf are not numbers a JSON record can hold)."""
    if value is None or isinstance(value, bool):
        return None
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


@dataclass(frozen=True)
class Reason:
    """One reason: a stable ``code``, a ``message`` for people, the measured ``value`` and the
    ``limit`` it was judged against (in the unit the message names; None where none applies)."""

    code: str
    message: str
    value: float | None = None
    limit: float | None = None

    def __post_init__(self):
        if not isinstance(self.code, str) or not self.code:
            raise ValueError(f"a reason needs a non-empty code, got {self.code!r}")
        if not isinstance(self.message, str):
            raise ValueError(f"a reason's message must be text, got {type(self.message).__name__}")
        object.__setattr__(self, "code", str(self.code))
        object.__setattr__(self, "value", _number(self.value))
        object.__setattr__(self, "limit", _number(self.limit))

    def to_dict(self) -> dict:
        return {"code": self.code, "message": self.message, "value": self.value, "limit": self.limit}

    @classmethod
    def from_dict(cls, d: dict) -> "Reason":
        """A reason from its record (``code`` and ``message`` required); raises ValueError."""
        if not isinstance(d, dict) or "code" not in d or "message" not in d:
            raise ValueError(f"a reason record needs 'code' and 'message', got {d!r}")
        return cls(d["code"], d["message"], d.get("value"), d.get("limit"))

    def __str__(self) -> str:
        return self.message


def upgrade_reason(record) -> Reason:
    """A stored reason in today's form: a current record as it is, a plain string (written
    before reasons had codes) with the code ``legacy``. The one place old reasons are read."""
    if isinstance(record, Reason):
        return record
    if isinstance(record, str):
        return Reason(ReasonCode.LEGACY, record)
    if isinstance(record, dict) and "code" in record:
        return Reason.from_dict(record)
    return Reason(ReasonCode.LEGACY, "" if record is None else str(record))


def upgrade_reasons(records) -> list[Reason]:
    """:func:`upgrade_reason` over a stored list (None and a lone string read as lists)."""
    if records is None:
        return []
    if isinstance(records, (str, dict, Reason)):
        records = [records]
    return [upgrade_reason(r) for r in records]


def upgrade_gate(record: dict) -> dict:
    """A stored gate outcome in today's form ``{name, passed, code, message, value, limit,
    causes}``. Gates written before codes (``threshold`` and ``reason``) get the code
    ``legacy``; their ``name``, ``passed`` and numbers are kept."""
    if not isinstance(record, dict):
        return {"name": str(record), "passed": False, "code": ReasonCode.LEGACY.value, "message": str(record),
                "value": None, "limit": None, "causes": []}
    if "code" in record and "message" in record:
        return dict(record, causes=[upgrade_reason(c).to_dict() for c in record.get("causes") or []])
    return {"name": record.get("name"), "passed": bool(record.get("passed")), "code": ReasonCode.LEGACY.value,
            "message": "" if record.get("reason") is None else str(record.get("reason")),
            "value": _number(record.get("value")), "limit": _number(record.get("threshold")), "causes": []}


def upgrade_gates(records) -> list[dict]:
    """:func:`upgrade_gate` over a stored list of gates (None reads as no gates)."""
    return [upgrade_gate(g) for g in records or []]


def reason_codes(reasons) -> set[str]:
    """The codes of a list of reasons (Reason objects or records, old ones upgraded)."""
    return {r.code for r in upgrade_reasons(reasons)}
