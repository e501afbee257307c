"""Drift check: a vehicle's published coefficients on a mission's surface segments, as a service.

:meth:`DriftCheck.check` applies the version in service for the mission's magnetometer: the
heading against GPS course on straight surface running and |H| against IGRF along the track
(:func:`calibration.validation.validate`), flagged against the MAGCAL_DRIFT_* thresholds
(:func:`drift_reasons`) and stored with ``Store.drift.record``. A mission logged by another
magnetometer than the version was made for is flagged as a swapped sensor, never checked with
another sensor's coefficients. No Prefect: the flow ``drift_check`` (:mod:`pipelines.flows`)
runs it as one task.

May import: calibration, storage, config.settings, the standard library.
"""

from __future__ import annotations

import logging
import math

from calibration.coefficients import CoefficientSet
from calibration.reasons import Reason, ReasonCode
from calibration.validation import validate
from config.settings import MagcalSettings, get_settings
from storage.errors import UnitsMismatchError
from storage.sensors import document_sensor_id, same_sensor, trial_sensor_id
from storage.store import Store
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


class DriftCheck:
    """The drift check over one open store; ``log`` takes its progress lines (the flow's run
    logger; by default the ``magcal.drift`` logger)."""

    def __init__(self, store: Store, log: logging.Logger | logging.LoggerAdapter | None = None):
        self.store = store
        self.log = log or logging.getLogger("magcal.drift")

    def check(self, vehicle_id: str, trial_id: str) -> dict:
        """Check the vehicle's published coefficients on mission ``trial_id``; the check is stored
        and returned (``skipped`` with the reason when there is nothing to check it with)."""
        store = self.store
        record = store.trials.get(trial_id)
        document = store.versions.published_for_log(vehicle_id, trial_sensor_id(record))
        if document is None:
            return {"vehicle_id": vehicle_id, "trial_id": trial_id, "version": None, "skipped": True,
                    "reason": f"vehicle {vehicle_id} has no published coefficients to check"}
        check_document_units(document, record)
        swapped = swapped_sensor_reason(document, record)
        if swapped is not None:  # issue 17: never applied with another sensor's coefficients
            check_id = store.drift.record(vehicle_id, trial_id, document["version"], {"sensor_swapped": True},
                                          True, [swapped])
            self.log.warning("drift check %s of %s: %s", check_id, vehicle_id, swapped.message)
            return {"check_id": check_id, "vehicle_id": vehicle_id, "trial_id": trial_id,
                    "version": document["version"], "metrics": {"sensor_swapped": True}, "flagged": True,
                    "reasons": [swapped.to_dict()], "skipped": False}
        self.log.info("drift_check: started (version %s on mission %s)", document["version"], trial_id)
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
        (self.log.warning if flagged else self.log.info)("drift check %s of %s: %s", check_id, vehicle_id,
                                                         "; ".join(r.message for r in reasons) if flagged
                                                         else "within the thresholds")
        return {"check_id": check_id, "vehicle_id": vehicle_id, "trial_id": trial_id, "version": document["version"],
                "metrics": metrics, "flagged": flagged, "reasons": [r.to_dict() for r in reasons], "skipped": False}


__all__ = ["DriftCheck", "DRIFT_FLAG_CODES", "drift_reasons", "drift_flagged", "drift_verdict", "check_document_units",
           "swapped_sensor_reason"]
