"""The ``spin`` level (issue 17): a calibration from the spin test alone, as a flow.

For tethered ROVs and vehicles without GPS (BlueROV2/ArduSub), which can do a spin test but
never an out-and-back run with GPS course: the sphere fit against the IGRF intensity at the
site (the same ``sphere_fit`` task as the full method), its gates
(:func:`calibration.levels.spin_level_gates`) and a version with ``level: "spin"``, honestly
labelled — no back-stepping, no swing terms — with the history, reports, serving and the
champion/challenger rule of every other version. A spin-level version never replaces a
higher-level one automatically: it becomes a candidate.

May import: calibration, storage, pipelines, prefect, the standard library.
"""

from __future__ import annotations

import time

from pipelines import _env  # noqa: F401  (Prefect's environment before prefect)

from prefect import flow, get_run_logger, task

from calibration.coefficients import AXIS_ALIGNED, CoefficientSet
from calibration.errors import CalibrationError
from calibration.levels import SpinLevelSettings, spin_level_gates, spin_level_quality
from calibration.method import coefficient_document
from pipelines.artifacts import publish_run_artifacts
from pipelines.runs import SPIN_LEVEL_MODELS, calibration_settings, input_key, latest_spin_test, run_parameters
from calibration.record import GatesInputs, record_json
from pipelines.tasks import (TASK_OPTIONS, fitted_units, home_str, open_store,
                             sensor_of_trials, sphere_fit_task, start_run_task,
                             store_new_version, store_refusal_task)


@task(name="store_spin_level_version", **TASK_OPTIONS)
def store_spin_level_task(home: str, run_id: str, vehicle_id: str, trials: dict, key: str, sphere,
                          settings) -> dict:
    """The spin-level gates and a new version with ``level: "spin"`` (published, candidate or
    rejected); the run is finished with its outcome."""
    gate_settings = SpinLevelSettings(max_sphere_residual_nT=settings.gates.max_sphere_residual_nT,
                                      min_excitation=settings.min_excitation,
                                      max_predicted_heading_sigma_deg=settings.gates.max_predicted_heading_sigma_deg)
    gates = spin_level_gates(sphere.fit, sphere.reference, gate_settings)
    store = open_store(home)
    store.runs.record_step(run_id, "gates", record_json(GatesInputs(settings.gates)), [g.to_dict() for g in gates], 0.0)
    coefficients = CoefficientSet(tuple(sphere.fit.bias), tuple(sphere.fit.scale), model=AXIS_ALIGNED,
                                  gps_delay_s=settings.gps_delay_s)
    quality = spin_level_quality(sphere.fit, sphere.reference, gates, settings.min_excitation)
    document = coefficient_document(vehicle_id=vehicle_id, coefficients=coefficients, reference=sphere.reference,
                                    quality=quality, trials=trials, raw_units=fitted_units(store, trials))
    document["level"] = "spin"
    document["sensor_id"] = sensor_of_trials(store, trials, vehicle_id)
    document["run_id"] = run_id
    stored, reasons = store_new_version(home, run_id, vehicle_id, document, coefficients, gates, trials, key, 0.0)
    get_run_logger().info("spin-level version %s of %s stored as %s", stored["version"], vehicle_id, stored["status"])
    return {"vehicle_id": vehicle_id, "run_id": run_id, "version": stored["version"], "status": stored["status"],
            "reasons": reasons, "document": stored, "reused": False, "model": AXIS_ALIGNED, "level": "spin"}


@flow(name="calibrate_spin_level", flow_run_name="calibrate-spin-{vehicle_id}", persist_result=False,
      log_prints=False)
def calibrate_spin_level(vehicle_id: str, calibration_trial: str | None = None, home: str | None = None,
                         run_id: str | None = None) -> dict:
    """Calibrate one vehicle from its spin test alone (level ``spin``): the sphere fit against
    the IGRF intensity at the site, its gates, a version. Returns what
    :func:`pipelines.flows.calibrate_vehicle` returns, plus ``level``."""
    logger = get_run_logger()
    home = home_str(home)
    started = time.perf_counter()
    settings = calibration_settings()
    trials = latest_spin_test(open_store(home), vehicle_id, calibration_trial)
    key = input_key(trials, settings, SPIN_LEVEL_MODELS)
    started_run = start_run_task(home, vehicle_id, trials, key,
                                 dict(run_parameters(settings, SPIN_LEVEL_MODELS, key), level="spin"), run_id)
    if "previous" in started_run:
        found = started_run["previous"]
        return {"vehicle_id": vehicle_id, "run_id": found.get("run_id"), "version": found["version"],
                "status": found["status"], "reasons": [], "document": found, "reused": True, "level": "spin"}
    run_id = started_run["run_id"]
    try:
        sphere = sphere_fit_task(home, run_id, trials["calibration"], settings)
        outcome = store_spin_level_task(home, run_id, vehicle_id, trials, key, sphere, settings)
    except CalibrationError as e:
        outcome = store_refusal_task(home, run_id, vehicle_id, trials, key, "sphere_fit", str(e), e.reason("sphere_fit"))
        outcome["level"] = "spin"
    publish_run_artifacts(home, outcome)
    logger.info("calibrate_spin_level %s: version %s %s in %.2f s", vehicle_id, outcome["version"], outcome["status"],
                time.perf_counter() - started)
    return outcome


__all__ = ["calibrate_spin_level", "latest_spin_test", "SPIN_LEVEL_MODELS"]
