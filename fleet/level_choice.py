"""Which level a vehicle's trials allow (issue 17), decided from the catalog without Prefect.

The CLI's refusal of ``magcal calibrate`` without ``--level`` and the automatic processing's
choice under a vehicle's minimum level (:mod:`fleet.trial_processing`) ask the same question:
what does the whole method (level ``swing``) need that the trials do not have?

- a spin test and an out-and-back run, else at most level ``spin``
  (:meth:`storage.store.Store.latest_trial_set` says what is missing);
- GPS course on the out-and-back run (its ``gps_course_deg`` column), which the swing fit is
  fitted against;
- a separate validation trial when ``MAGCAL_GATE_REQUIRE_VALIDATION_TRIAL`` is set, since the
  whole method's gates would reject the version without one.

Without the last two the back-stepping still runs: level ``backstep``
(:data:`calibration.levels.LEVEL_TABLE`), whose validation trial is optional.

May import: calibration, storage, config.settings, the standard library (not Prefect).
"""

from __future__ import annotations

from config.settings import get_settings

#: The trial column the swing fit needs on the out-and-back run.
COURSE_COLUMN = "gps_course_deg"


def swing_missing(store, vehicle_id: str, trials: dict) -> str | None:
    """Why the whole method (level ``swing``) cannot calibrate these trials — one phrase naming
    what is missing — or None when it can. ``trials``: kind → trial id, with calibration and
    out_and_back."""
    run = store.trials.get(trials["out_and_back"])
    if COURSE_COLUMN not in run.columns_present:
        return (f"its out_and_back trial {run.trial_id} has no GPS course ({COURSE_COLUMN}), which the swing fit "
                "is fitted against")
    if "validation" not in trials and get_settings().gate_require_validation_trial:
        return (f"vehicle {vehicle_id} has no validation trial, which the whole method needs here "
                "(MAGCAL_GATE_REQUIRE_VALIDATION_TRIAL)")
    return None


def backstep_hint(vehicle_id: str) -> str:
    """The command that calibrates without the swing."""
    return f"`magcal calibrate --vehicle {vehicle_id} --level backstep`"


__all__ = ["swing_missing", "backstep_hint", "COURSE_COLUMN"]
