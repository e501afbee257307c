"""Drift check: the vehicle's current published coefficients on a mission's surface segments.

Heading against GPS course on straight surface running and |H| against IGRF along the track
(:func:`calibration.validation.validate`), flagged against the MAGCAL_DRIFT_* thresholds and
stored with ``Store.drift.record``.

May import: calibration, storage, pipelines, prefect, the standard library.
"""

from __future__ import annotations

import math

from prefect.artifacts import create_markdown_artifact
from pipelines import _env  # noqa: F401

from prefect import flow, get_run_logger, task

from calibration.coefficients import CoefficientSet
from calibration.reasons import Reason, ReasonCode
from calibration.validation import validate
from pipelines.artifacts import artifact_key, drift_markdown
from config.settings import MagcalSettings, get_settings
from pipelines.tasks import TASK_OPTIONS, home_str, open_store, timed_step
from storage.errors import UnitsMismatchError
from storage.sensors import document_sensor_id, same_sensor, trial_sensor_id
from storage.units import stored_units


#: The drift reasons that flag a check (``drift_no_heading_check`` is a note, not a flag).
DRIFT_FLAG_CODES = frozenset({ReasonCode.DRIFT_HEADING_RMS, ReasonCode.DRIFT_TOTAL_RMS})


def drift_reasons(metrics: dict, settings: MagcalSettings) -> list[Reason]:
    """The reasons of a mission's validation metrics against the drift thresholds: heading RMS
    [deg] or |H| RMS [nT] beyond its limit, or the heading not checked (no GPS course)."""
    reasons = []
    rms = metrics.get("heading_rms_deg")
    if rms is None or not math.isfinite(rms):
        reasons.append(Reason(ReasonCode.DRIFT_NO_HEADING_CHECK, "the mission has no straight surface running with "
                              "GPS course: heading not checked", None, settings.drift_max_heading_rms_deg))
    elif rms > settings.drift_max_heading_rms_deg:
        reasons.append(Reason(ReasonCode.DRIFT_HEADING_RMS, f"heading RMS against GPS course {rms:.2f} deg exceeds "
                              f"{settings.drift_max_heading_rms_deg:g} deg", rms, settings.drift_max_heading_rms_deg))
    total = metrics.get("total_rms_error_nT")
    if total is not None and math.isfinite(total) and total > settings.drift_max_total_rms_nt:
        reasons.append(Reason(ReasonCode.DRIFT_TOTAL_RMS, f"|H| RMS against IGRF {total:.0f} nT exceeds "
                              f"{settings.drift_max_total_rms_nt:g} nT", total, settings.drift_max_total_rms_nt))
    return reasons


def drift_flagged(reasons) -> bool:
    """Whether a drift check's reasons flag it: by their codes only."""
    return any(r.code in DRIFT_FLAG_CODES for r in reasons)


def drift_verdict(metrics: dict, settings: MagcalSettings) -> tuple[bool, list[Reason]]:
    """(flagged, reasons) of a mission's validation metrics against the drift thresholds."""
    reasons = drift_reasons(metrics, settings)
    return drift_flagged(reasons), reasons


def check_document_units(document: dict, record) -> None:
    """Refuse to apply a document to a trial in other units than it was fitted on (a document
    fitted in nT on a mission logged in counts, say); documents without ``raw_units`` (made
    before units were checked) are not checked. Raises :class:`storage.errors.UnitsMismatchError`."""

    fitted = document.get("raw_units")
    units = stored_units(record.units)
    if fitted is not None and units.fitted_units != fitted:
        raise UnitsMismatchError(
            f"version {document.get('version')} of {document.get('vehicle_id')} was fitted on raw readings in "
            f"{fitted}, but the mission trial {record.trial_id} is in {units}: it cannot be checked with it; "
            "ingest the mission with the --units of the calibration trials", units=(fitted, str(units)),
            trial_ids=(str(document.get("trials", {}).get("calibration")), record.trial_id))


def swapped_sensor_reason(document: dict, record) -> Reason | None:
    """Why a mission cannot be checked with (nor calibrated by) the published version: it was
    logged by another magnetometer than the version was made for (a swapped compass); None if
    it is the same sensor."""
    made_for, logged_by = document_sensor_id(document), trial_sensor_id(record)
    if same_sensor(made_for, logged_by):  # an unnamed sensor is the vehicle's one
        return None
    return Reason(ReasonCode.SENSOR_SWAPPED,
                  f"sensor swapped: mission {record.trial_id} was logged by magnetometer {logged_by}, but version "
                  f"{document.get('version')} was made for {made_for}; its coefficients are not applied — calibrate "
                  "the new sensor (spin test and out-and-back run)")


@task(name="drift_metrics", **TASK_OPTIONS)
def drift_task(home: str, vehicle_id: str, trial_id: str) -> dict:
    store = open_store(home)
    document = store.versions.published_for_log(vehicle_id, trial_sensor_id(store.trials.get(trial_id)))
    if document is None:
        return {"vehicle_id": vehicle_id, "trial_id": trial_id, "version": None, "skipped": True,
                "reason": f"vehicle {vehicle_id} has no published coefficients to check"}
    check_document_units(document, store.trials.get(trial_id))
    swapped = swapped_sensor_reason(document, store.trials.get(trial_id))
    if swapped is not None:  # issue 17: never applied with another sensor's coefficients
        check_id = store.drift.record(vehicle_id, trial_id, document["version"], {"sensor_swapped": True},
                                            True, [swapped])
        get_run_logger().warning("drift check %s of %s: %s", check_id, vehicle_id, swapped.message)
        return {"check_id": check_id, "vehicle_id": vehicle_id, "trial_id": trial_id, "version": document["version"],
                "metrics": {"sensor_swapped": True}, "flagged": True, "reasons": [swapped.to_dict()], "skipped": False}
    with timed_step("drift_check", f"version {document['version']} on mission {trial_id}"):
        coefficients = CoefficientSet.from_document(document)
        trial = store.trials.load(trial_id)
        missing = [c for c in coefficients.current_channels if c not in trial.currents]
        if missing:  # issue 16: the compensation needs the mission's currents
            return {"vehicle_id": vehicle_id, "trial_id": trial_id, "version": document["version"], "skipped": True,
                    "reason": f"version {document['version']} compensates the thruster current of "
                              f"{', '.join(missing)}, which mission {trial_id} does not log"}
        metrics = validate(trial, coefficients).to_dict()
        flagged, reasons = drift_verdict(metrics, get_settings())
        check_id = store.drift.record(vehicle_id, trial_id, document["version"], metrics, flagged, reasons)
    logger = get_run_logger()
    (logger.warning if flagged else logger.info)("drift check %s of %s: %s", check_id, vehicle_id,
                                                 "; ".join(r.message for r in reasons) if flagged
                                                 else "within the thresholds")
    return {"check_id": check_id, "vehicle_id": vehicle_id, "trial_id": trial_id, "version": document["version"],
            "metrics": metrics, "flagged": flagged, "reasons": [r.to_dict() for r in reasons], "skipped": False}


@flow(name="drift_check", flow_run_name="drift-{vehicle_id}", persist_result=False)
def drift_check(vehicle_id: str, trial_id: str, home: str | None = None) -> dict:
    """Check the vehicle's published coefficients on a mission trial; store and flag the result."""

    home = home_str(home)
    check = drift_task(home, vehicle_id, trial_id)
    if not check.get("skipped"):
        create_markdown_artifact(key=artifact_key("drift", vehicle_id), markdown=drift_markdown(check),
                                 description=f"Drift check of {vehicle_id}")
    return check
