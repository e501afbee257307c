"""What a calibration run is computed from, decided without Prefect: its level, trials,
settings and input key (:class:`RunInputs`).

The run service (:class:`fleet.calibration_run.CalibrationRun`) resolves every calibration's
inputs here, whoever asks for it — the CLI, the API's "start a calibration" (which answers with
the run id before the run starts), the automatic processing — so equal inputs at one level have
one input key, and so one idempotency, everywhere.

May import: calibration, storage, config.settings, the standard library (not Prefect).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

from calibration.levels import Level, level_of
from calibration.method import CalibrationSettings, MethodSettings
from calibration.names import LevelName, TrialKind
from config.settings import get_settings
from fleet.errors import TrialMismatchError
from storage.errors import NotFoundError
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
            raise TrialMismatchError(f"trial {trial_id} belongs to vehicle {record.vehicle_id}, not {vehicle_id}",
                                     trial_id=trial_id)
        if record.kind != kind:
            raise TrialMismatchError(f"trial {trial_id} is a {record.kind} trial, not a {kind} trial",
                                     trial_id=trial_id)
    check_trial_units(records)
    sensor_of_records(records)  # one magnetometer (issue 17)
    return chosen


def latest_spin_test(store, vehicle_id: str, calibration_trial: str | None = None) -> dict[str, str]:
    """``{"calibration": trial_id}``: the one given (checked to be the vehicle's spin test),
    else the vehicle's newest calibration trial. NotFoundError when it has none."""
    if calibration_trial is not None:
        record = store.trials.get(calibration_trial)
        if record.vehicle_id != vehicle_id:
            raise TrialMismatchError(f"trial {calibration_trial} belongs to vehicle {record.vehicle_id}, not {vehicle_id}",
                                     trial_id=calibration_trial)
        if record.kind != "calibration":
            raise TrialMismatchError(f"trial {calibration_trial} is a {record.kind} trial, not a calibration trial",
                                     trial_id=calibration_trial)
        return {"calibration": calibration_trial}
    found, _ = store.trials.list(vehicle_id, kind="calibration", limit=1)
    if not found:
        raise NotFoundError(f"vehicle {vehicle_id} has no calibration trial (spin test); ingest one before calibrating")
    return {"calibration": found[0].trial_id}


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
    """Everything a calibration run is computed from — its level, trial ids, the numerics'
    settings and the models asked for — and so the one owner of its input key (issue 14 item 2).

    level : its :class:`calibration.levels.Level`; trials : trial kind → trial id;
    models : MAGCAL_MODELS (:data:`calibration.method.MODEL_CHOICES`; a level that fits its own
    models — spin, backstep — ignores it)
    """

    vehicle_id: str
    level: Level
    trials: dict
    settings: CalibrationSettings
    models: str = "both"

    @classmethod
    def resolve(cls, store, vehicle_id: str, level=LevelName.SWING, trials: dict | None = None,
                tolerance_nT: float | None = None) -> "RunInputs":
        """The trials at ``level`` — those given (kind → trial id or None), the rest the latest
        complete set (:func:`resolve_trials`; at a level without an out-and-back run, the newest
        spin test alone, :func:`latest_spin_test`) — and the settings from MAGCAL_* with a per-run
        back-stepping tolerance [nT] where the level has one."""
        level, trials = level_of(level), dict(trials or {})
        if level.needs_out_and_back:
            chosen = resolve_trials(store, vehicle_id, trials.get(TrialKind.CALIBRATION),
                                    trials.get(TrialKind.OUT_AND_BACK), trials.get(TrialKind.VALIDATION))
            settings = calibration_settings(tolerance_nT)
        else:
            chosen = latest_spin_test(store, vehicle_id, trials.get(TrialKind.CALIBRATION))
            settings = calibration_settings()
        return cls(vehicle_id, level, chosen, settings, get_settings().models)

    @property
    def key_tag(self) -> str:
        """The models part of the input key: the level's tag (:attr:`calibration.levels.Level.key_tag`)."""
        return self.level.key_tag(self.models)

    @property
    def key(self) -> str:
        """The input key (:func:`input_key`): equal keys mean the same calibration."""
        return input_key(self.trials, self.settings, self.key_tag)

    def parameters(self) -> dict:
        """The parameters recorded with the run (its level among them)."""
        return dict(run_parameters(self.settings, self.key_tag, self.key), level=self.level.name.value)

    def method_settings(self) -> MethodSettings:
        """What the level's steps are told."""
        return self.level.method_settings(self.settings, self.models)
