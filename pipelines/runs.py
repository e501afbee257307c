"""What a calibration run is, decided without Prefect: its trials, settings and input key.

The flow (:func:`pipelines.flows.calibrate_vehicle`) and the API's "start a calibration"
(:func:`pipelines.automation.start_calibration`) both call these, so a run started from the API
has the same input key — and so the same idempotency — as one the inbox starts.

May import: calibration, storage, config.settings, the standard library (not Prefect).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

from calibration.method import CalibrationSettings, MethodSettings
from config.settings import get_settings
from storage.errors import NotFoundError
from storage.sensors import sensor_of_records
from storage.units import check_trial_units

#: The models part of a spin-level run's input key (so it never equals a full run's).
SPIN_LEVEL_MODELS = "spin-level"
#: The models part of a backstep-level run's input key (so it never equals a swing-level run's).
BACKSTEP_LEVEL_MODELS = "backstep-level"


def resolve_trials(store, vehicle_id: str, calibration: str | None = None, out_and_back: str | None = None,
                   validation: str | None = None) -> dict[str, str]:
    """The trials to use: those given, the rest from the vehicle's latest complete set; each
    checked to exist, belong to the vehicle and be of its kind, and all of them checked to be in
    units one fit can combine (:func:`storage.units.check_trial_units`: no counts with a physical
    unit, no two sensors' counts) and to come from one magnetometer — before any fit, for the CLI, the API and the automatic
    processing alike."""
    given = {"calibration": calibration, "out_and_back": out_and_back, "validation": validation}
    chosen = {k: v for k, v in given.items() if v is not None}
    if "calibration" not in chosen or "out_and_back" not in chosen:
        latest = store.trials.latest_set(vehicle_id)
        for kind in ("calibration", "out_and_back"):
            chosen.setdefault(kind, latest[kind])
        if validation is None and "validation" in latest:
            chosen["validation"] = latest["validation"]
    records = store.trials.records(chosen)
    for kind, record in records.items():
        trial_id = record.trial_id
        if record.vehicle_id != vehicle_id:
            raise ValueError(f"trial {trial_id} belongs to vehicle {record.vehicle_id}, not {vehicle_id}")
        if record.kind != kind:
            raise ValueError(f"trial {trial_id} is a {record.kind} trial, not a {kind} trial")
    check_trial_units(records)
    sensor_of_records(records)  # one magnetometer (issue 17)
    return chosen


def latest_spin_test(store, vehicle_id: str, calibration_trial: str | None = None) -> dict[str, str]:
    """``{"calibration": trial_id}``: the one given (checked to be the vehicle's spin test),
    else the vehicle's newest calibration trial. NotFoundError when it has none."""
    if calibration_trial is not None:
        record = store.trials.get(calibration_trial)
        if record.vehicle_id != vehicle_id:
            raise ValueError(f"trial {calibration_trial} belongs to vehicle {record.vehicle_id}, not {vehicle_id}")
        if record.kind != "calibration":
            raise ValueError(f"trial {calibration_trial} is a {record.kind} trial, not a calibration trial")
        return {"calibration": calibration_trial}
    found, _ = store.trials.list(vehicle_id, kind="calibration", limit=1)
    if not found:
        raise NotFoundError(f"vehicle {vehicle_id} has no calibration trial (spin test); ingest one before calibrating")
    return {"calibration": found[0].trial_id}


def level_run_inputs(store, vehicle_id: str, level: str, trials: dict | None = None,
                     tolerance_nT: float | None = None) -> tuple[dict, str, dict]:
    """``(trials, input key, run parameters)`` of a calibration at ``level`` (spin, backstep or
    swing: :data:`calibration.names.LEVELS`), computed as its flow computes them, so the API's
    "start a calibration" recognises a repeat at every level. ``trials``: kind → trial id (the
    rest the latest set; at level spin the spin test alone)."""
    trials = trials or {}
    if level == "spin":
        chosen = latest_spin_test(store, vehicle_id, trials.get("calibration"))
        settings = calibration_settings()
        key = input_key(chosen, settings, SPIN_LEVEL_MODELS)
        return chosen, key, dict(run_parameters(settings, SPIN_LEVEL_MODELS, key), level="spin")
    inputs = RunInputs.resolve(store, vehicle_id, trials.get("calibration"), trials.get("out_and_back"),
                               trials.get("validation"), tolerance_nT)
    if level == "backstep":
        key = input_key(inputs.trials, inputs.settings, BACKSTEP_LEVEL_MODELS)
        return inputs.trials, key, dict(run_parameters(inputs.settings, BACKSTEP_LEVEL_MODELS, key), level="backstep")
    return inputs.trials, inputs.key, inputs.parameters()


def calibration_settings(tolerance_nt: float | None = None) -> CalibrationSettings:
    """The numerics' settings from MAGCAL_* with a per-run tolerance [nT]."""
    return get_settings().calibration_settings(tolerance_nT=tolerance_nt)


def input_key(trials: dict, settings: CalibrationSettings, models: str = "both") -> str:
    """SHA-256 of the trial ids, every setting and the models fitted: equal keys mean the same
    calibration."""
    text = json.dumps({"trials": {k: trials[k] for k in sorted(trials)}, "settings": settings.to_dict(),
                       "models": models}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def run_parameters(settings: CalibrationSettings, models: str, key: str) -> dict:
    """The parameters recorded with a run."""
    return {"settings": settings.to_dict(), "models": models, "input_key": key}


@dataclass(frozen=True)
class RunInputs:
    """Everything a calibration run is computed from — its trial ids, the numerics' settings and
    the models fitted — and so the one owner of its input key (issue 14 item 2): the flow, the
    API's "start a calibration" and the automatic processing all build one with :meth:`resolve`,
    so a run is recognised as calibrated before whichever way it is asked for.

    trials : trial kind → trial id; models : one of :data:`calibration.method.MODEL_CHOICES`
    """

    vehicle_id: str
    trials: dict
    settings: CalibrationSettings
    models: str = "both"

    @classmethod
    def resolve(cls, store, vehicle_id: str, calibration: str | None = None, out_and_back: str | None = None,
                validation: str | None = None, tolerance_nT: float | None = None) -> "RunInputs":
        """The trials (:func:`resolve_trials`: those given, the rest the latest complete set), the
        settings from MAGCAL_* with a per-run tolerance [nT] and MAGCAL_MODELS."""
        trials = resolve_trials(store, vehicle_id, calibration, out_and_back, validation)
        return cls(vehicle_id, trials, calibration_settings(tolerance_nT), get_settings().models)

    @property
    def key(self) -> str:
        """The input key (:func:`input_key`): equal keys mean the same calibration."""
        return input_key(self.trials, self.settings, self.models)

    def parameters(self) -> dict:
        """The parameters recorded with the run."""
        return run_parameters(self.settings, self.models, self.key)

    def method_settings(self) -> MethodSettings:
        """What the numerics' steps are told."""
        return MethodSettings(self.settings, self.models)
