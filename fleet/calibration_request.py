"""What a calibration asks for — a level, a magnetometer, trials — checked before a flow starts,
for ``magcal calibrate --level L --sensor S`` and ``POST /v1/vehicles/{id}/calibrations``
``{"level": L, "sensor": S}`` alike (issue 17; docs/api.md "Start a calibration").

One place for these refusals: each is a :class:`fleet.errors.CalibrationRequestError` with a
stable ``code`` and the HTTP ``status`` the API answers with; the CLI prints the same line and
exits 2.

- :class:`SensorSpinTestMissingError` (``sensor_spin_test_missing``, 404): the magnetometer
  named logged no spin test (nor is there an unnamed one);
- :class:`SpinTestOnlyError` (``spin_test_only``, 409): the vehicle has a spin test but no
  out-and-back run — calibrate at level spin;
- :class:`SwingNotPossibleError` (``swing_not_possible``, 409): the trials lack what the swing
  needs (:func:`fleet.level_choice.swing_missing`) — calibrate at level backstep;
- :class:`SpinLevelTrialsError` (``spin_level_trials``, 422): out-and-back or validation
  trials named at level spin.

A vehicle, trial or set the store does not have stays the store's NotFoundError (404, exit 2).

May import: calibration, storage, fleet, the standard library.
"""

from __future__ import annotations

from calibration.names import LevelName
from fleet.errors import SensorSpinTestMissingError, SpinLevelTrialsError, SpinTestOnlyError, SwingNotPossibleError
from fleet.level_choice import backstep_hint, swing_missing
from fleet.run_inputs import latest_spin_test, resolve_trials
from storage.errors import NotFoundError
from storage.sensors import latest_trials_of_sensor
from storage.vehicles import known_vehicle


def sensor_trials(store, vehicle_id: str, sensor: str, trials: dict, kinds) -> dict[str, str]:
    """``trials`` (kind → trial id) with the kinds not named filled with the magnetometer
    ``sensor``'s newest (:func:`storage.sensors.latest_trials_of_sensor`: an unnamed trial where
    it logged none of a kind); :class:`SensorSpinTestMissingError` when it has no spin test."""
    found = latest_trials_of_sensor(store, vehicle_id, sensor, kinds)
    chosen = dict(trials)
    for kind in kinds:
        if chosen.get(kind) is None and kind in found:
            chosen[kind] = found[kind]
    if "calibration" not in found:
        raise SensorSpinTestMissingError(f"vehicle {vehicle_id} has no spin test (calibration trial) logged by "
                                         f"magnetometer {sensor} (nor an unnamed one): ingest one with --sensor "
                                         f"{sensor}")
    return chosen


def refuse_trials_beside_the_spin_test(level: str, trials: dict) -> None:
    """:class:`SpinLevelTrialsError` when ``trials`` (kind → id or None) name an out-and-back or
    validation trial for a calibration at level spin (the first check: nothing is looked up)."""
    if level == LevelName.SPIN and (trials.get("out_and_back") is not None or trials.get("validation") is not None):
        raise SpinLevelTrialsError("--level spin uses the spin test alone: leave out --out-and-back-trial and "
                                   "--validation-trial")


def named_trials_exist(store, trials: dict, named_by: dict[str, str]) -> None:
    """A trial named (kind → id) that the store does not hold is told by what named it
    (``named_by[kind]``: ``--calibration-trial: no trial …``), before anything else is looked up."""
    for kind, trial_id in trials.items():
        try:
            store.trials.get(trial_id)
        except NotFoundError as e:
            raise NotFoundError(f"{named_by.get(kind, kind)}: {e}") from None


def checked_calibration_trials(store, vehicle_id: str, level: str = LevelName.SWING, sensor: str | None = None,
                               trials: dict | None = None, named_by: dict[str, str] | None = None
                               ) -> dict[str, str]:
    """The trials (kind → id) a calibration of ``vehicle_id`` at ``level`` (spin, backstep or
    swing) uses: those named, the rest the newest of ``sensor`` (when given), else the latest
    set (at level spin the newest spin test alone) — every refusal of the module's docstring
    raised first, before any flow starts. With ``named_by`` (kind → how the caller named the
    trial: the CLI's options), the vehicle is checked first (:func:`storage.vehicles.known_vehicle`)
    and a named trial the store lacks is told by that name."""
    trials = {kind: trial_id for kind, trial_id in (trials or {}).items() if trial_id is not None}
    refuse_trials_beside_the_spin_test(level, trials)
    if named_by is not None:
        known_vehicle(store, vehicle_id)
        named_trials_exist(store, trials, named_by)
    if level == LevelName.SPIN:
        if sensor is not None:
            trials = sensor_trials(store, vehicle_id, sensor, trials, ("calibration",))
        return latest_spin_test(store, vehicle_id, trials.get("calibration"))
    if sensor is not None:
        trials = sensor_trials(store, vehicle_id, sensor, trials, ("calibration", "out_and_back", "validation"))
    try:
        chosen = resolve_trials(store, vehicle_id, trials.get("calibration"), trials.get("out_and_back"),
                                trials.get("validation"))
    except NotFoundError as e:
        if level == LevelName.SWING and "out_and_back" not in trials and "no out_and_back" in str(e):
            spins, _ = store.trials.list(vehicle_id, kind="calibration", limit=1)
            if spins:
                raise SpinTestOnlyError(
                    f"vehicle {vehicle_id} has a spin test ({spins[0].trial_id}) but no out_and_back trial, which "
                    "the back-stepping and the swing fit need (an out-and-back run with GPS course); calibrate from "
                    f"the spin test alone with `magcal calibrate --vehicle {vehicle_id} --level spin`") from None
        raise
    if level == LevelName.SWING:
        missing = swing_missing(store, vehicle_id, chosen)
        if missing is not None:
            raise SwingNotPossibleError(f"vehicle {vehicle_id} cannot be calibrated by the whole method: {missing}; "
                                        f"calibrate without the swinging fit with {backstep_hint(vehicle_id)}")
    return chosen


__all__ = ["sensor_trials", "refuse_trials_beside_the_spin_test", "named_trials_exist", "checked_calibration_trials"]
