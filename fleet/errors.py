"""The refusals of the run service: what a calibration asked for that the store cannot give.

Each has a stable ``code`` (the reason code the CLI and the API's problem+json name) and the
HTTP ``status`` the API answers with; the CLI prints the message in one line and exits 2. They
are ValueErrors too: a user's mistake, not a bug.

May import: the standard library.
"""

from __future__ import annotations


class CalibrationRequestError(ValueError):
    """A calibration asked for that the vehicle's trials cannot give; ``code`` is stable,
    ``status`` the API's answer."""

    code = "calibration_request"
    status = 422


class SensorSpinTestMissingError(CalibrationRequestError, LookupError):
    """The magnetometer named logged no spin test, and the vehicle has no unnamed one."""

    code = "sensor_spin_test_missing"
    status = 404


class SpinTestOnlyError(CalibrationRequestError):
    """A spin test but no out-and-back run: only level spin can calibrate the vehicle."""

    code = "spin_test_only"
    status = 409


class SwingNotPossibleError(CalibrationRequestError):
    """The trials lack what the swinging fit needs: level backstep can calibrate them."""

    code = "swing_not_possible"
    status = 409


class TrialMismatchError(CalibrationRequestError):
    """A trial named for a calibration that belongs to another vehicle or is of another kind
    (``value``: the trial id)."""

    code = "trial_mismatch"
    status = 422

    def __init__(self, message: str, *, trial_id: str | None = None):
        super().__init__(message)
        self.value = trial_id


class SpinLevelTrialsError(CalibrationRequestError):
    """Out-and-back or validation trials named for a spin-level calibration."""

    code = "spin_level_trials"
    status = 422


__all__ = ["CalibrationRequestError", "SensorSpinTestMissingError", "SpinTestOnlyError", "SwingNotPossibleError",
           "TrialMismatchError", "SpinLevelTrialsError"]
