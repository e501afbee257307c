"""What a calibration run is, decided without Prefect: its trials, settings and input key.

The flow (:func:`pipelines.flows.calibrate_vehicle`) and the API's "start a calibration"
(:func:`pipelines.automation.start_calibration`) both call these, so a run started from the API
has the same input key — and so the same idempotency — as one the inbox starts.

May import: calibration, storage, config.settings, the standard library (not Prefect).
"""

from __future__ import annotations

import hashlib
import json

from calibration.method import CalibrationSettings
from config.settings import get_settings
from storage.units import check_trial_units


def resolve_trials(store, vehicle_id: str, calibration: str | None = None, out_and_back: str | None = None,
                   validation: str | None = None) -> dict[str, str]:
    """The trials to use: those given, the rest from the vehicle's latest complete set; each
    checked to exist, belong to the vehicle and be of its kind, and all of them checked to be in
    units one fit can combine (:func:`storage.units.check_trial_units`: no counts with a physical
    unit, no two sensors' counts) — before any fit, for the CLI, the API and the automatic
    processing alike."""
    given = {"calibration": calibration, "out_and_back": out_and_back, "validation": validation}
    chosen = {k: v for k, v in given.items() if v is not None}
    if "calibration" not in chosen or "out_and_back" not in chosen:
        latest = store.latest_trial_set(vehicle_id)
        for kind in ("calibration", "out_and_back"):
            chosen.setdefault(kind, latest[kind])
        if validation is None and "validation" in latest:
            chosen["validation"] = latest["validation"]
    records = {}
    for kind, trial_id in chosen.items():
        record = store.get_trial(trial_id)
        if record.vehicle_id != vehicle_id:
            raise ValueError(f"trial {trial_id} belongs to vehicle {record.vehicle_id}, not {vehicle_id}")
        if record.kind != kind:
            raise ValueError(f"trial {trial_id} is a {record.kind} trial, not a {kind} trial")
        records[kind] = record
    check_trial_units(records)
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
