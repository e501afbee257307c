"""Exception types of the calibration numerics.

Each says what the data lack and what to do about it, in words an engineer at a trial can act
on. Every one derives from :class:`CalibrationError`, so callers that only need to know "the
calibration could not be done" catch one type.
"""


class CalibrationError(Exception):
    """The calibration cannot be computed from the data given."""


class ParameterError(CalibrationError, ValueError):
    """A setting is outside its declared limits (the message names it, the rule and the value)."""


class ReferenceDateError(CalibrationError, ValueError):
    """The date is outside the span the IGRF-14 model covers (1900-2030)."""


class NonRealFitError(CalibrationError):
    """The spherical fit gives non-real coefficients: the rotations were not rich enough."""


class InsufficientExcitationError(CalibrationError):
    """An axis barely varies during the spin test, so its bias and scale are not determined.

    Attributes
    ----------
    axis : str
        ``"x"``, ``"y"`` or ``"z"``.
    excitation : float
        The measured excitation of that axis [-], see :func:`calibration.sphere.axis_excitation`.
    """

    def __init__(self, message: str, *, axis: str, excitation: float):
        super().__init__(message)
        self.axis = axis
        self.excitation = excitation


class LegDetectionError(CalibrationError):
    """No outbound and return legs (two reciprocal, steady, submerged headings) were found."""


class SwingReferenceError(CalibrationError):
    """Too few samples of straight, steady surface running to fit the swing terms."""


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
