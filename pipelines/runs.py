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
from storage.sensors import sensor_of_records
from storage.units import check_trial_units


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
