"""Exception types of the calibration numerics.

Each says what the data lack and what to do about it, in words an engineer at a trial can act
on. Every one derives from :class:`CalibrationError`, so callers that only need to know "the
calibration could not be done" catch one type; each type has a stable ``code`` and
:meth:`CalibrationError.reason` gives the refusal as a :class:`calibration.reasons.Reason`.
"""

from calibration.reasons import Reason, ReasonCode


class CalibrationError(Exception):
    """The calibration cannot be computed from the data given."""

    code = ReasonCode.CALIBRATION_REFUSED
    #: The measured value and the limit it failed, where the refusal has them.
    value: float | None = None
    limit: float | None = None

    def reason(self, step: str | None = None) -> Reason:
        """The refusal as a reason: this type's code, the message (prefixed by the step that
        refused, when given), the value and the limit."""
        return Reason(self.code, f"{step}: {self}" if step else str(self), self.value, self.limit)


class ParameterError(CalibrationError, ValueError):
    """A setting is outside its declared limits (the message names it, the rule and the value)."""

    code = ReasonCode.PARAMETER_OUT_OF_RANGE


class ReferenceDateError(CalibrationError, ValueError):
    """The date is outside the span the IGRF-14 model covers (1900-2030)."""

    code = ReasonCode.REFERENCE_DATE_OUT_OF_RANGE


class NonRealFitError(CalibrationError):
    """The spherical fit gives non-real coefficients: the rotations were not rich enough."""

    code = ReasonCode.SPHERE_FIT_NOT_REAL


class InsufficientExcitationError(CalibrationError):
    """An axis barely varies during the spin test, so its bias and scale are not determined.

    Attributes
    ----------
    axis : str
        ``"x"``, ``"y"`` or ``"z"``.
    excitation : float
        The measured excitation of that axis [-], see :func:`calibration.sphere.axis_excitation`.
    """

    code = ReasonCode.INSUFFICIENT_EXCITATION

    def __init__(self, message: str, *, axis: str, excitation: float, min_excitation: float | None = None):
        super().__init__(message)
        self.axis = axis
        self.excitation = excitation
        self.value, self.limit = excitation, min_excitation


class LegDetectionError(CalibrationError):
    """No outbound and return legs (two reciprocal, steady headings in one depth regime) were found."""

    code = ReasonCode.LEGS_NOT_FOUND


class SwingReferenceError(CalibrationError):
    """Too few samples of straight, steady surface running to fit the swing terms."""

    code = ReasonCode.SWING_REFERENCE_TOO_SHORT


def check_positive(name: str, value: float) -> float:
    """Return ``value`` if it is a finite number > 0, else raise :class:`ParameterError`."""
    value = float(value)
    if not value > 0 or value != value or value == float("inf"):
        raise ParameterError(f"{name} must be > 0, got {value!r}")
    return value


def check_range(name: str, value: float, low: float, high: float) -> float:
    """Return ``value`` if ``low <= value <= high``, else raise :class:`ParameterError`."""
    value = float(value)
    if not (low <= value <= high):
        raise ParameterError(f"{name} must be in [{low}, {high}], got {value!r}")
    return value
