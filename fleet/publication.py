"""Champion and challenger: may a new calibration replace the version in service? (issue 17)

Gates are absolute; a calibration that passes them can still be worse than the one the vehicle
flies with. Before a new version (the *challenger*) is published automatically, it and the
published version (the *champion*) are evaluated on the same data — the challenger's
validation trial (its out-and-back run when it has none) and the vehicle's latest mission log —
against the same reference, as the model choice of a run does (:func:`calibration.method.
choose_model`): GPS course on straight surface running, on the challenger's own trial corrected
for the water current the challenger's full fit estimated on that day (as logged when it has
no full fit), on a mission log as logged (that day's current is unknown); and the IGRF intensity along the
track. Each version applies its own coefficients, swing terms and GPS delay (the swing terms
were fitted with that delay).

The challenger is published when on every data set where both have a heading figure its
heading RMS is at most ``MAGCAL_CHAMPION_TOLERANCE_DEG`` worse than the champion's; where no
data set has a heading figure (no GPS course), the |H| RMS against IGRF decides with
``MAGCAL_CHAMPION_TOLERANCE_NT``. Otherwise — or when nothing could be compared — it is stored
as a ``candidate``, the comparison recorded, and an engineer publishes it
(`magcal publish --vehicle V --version N --reason TEXT`) or rejects it (`magcal reject …`).
A vehicle's first version has no champion and follows the gates alone. The champion is the
published version of the challenger's magnetometer (:func:`champion_of`): the first version of a
sensor has none, except that a named sensor's first version is compared with the unnamed
sensor's and kept as a candidate.

May import: calibration, storage, config.settings, the standard library (not Prefect).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from calibration.coefficients import CoefficientSet
from calibration.errors import CalibrationError
from calibration.frames import AttitudeTrig
from calibration.full import current_corrected_course
from calibration.levels import document_level, level_rank
from calibration.reference import TrackReference, reference_along_track
from calibration.swing import HeadingReference, heading_reference
from calibration.validation import LevelledField, heading_errors_deg, levelled_field
from storage.sensors import DEFAULT_SENSOR, document_sensor_id
from storage.units import stored_units


def heading_and_total_rms(trial, coefficients: CoefficientSet, track=None, heading_ref=None,
                          attitude: AttitudeTrig | None = None, field: LevelledField | None = None) -> dict:
    """Heading RMS against GPS course on straight surface running [deg] and |H| RMS against the
    IGRF intensity along the track [nT] of one coefficient set on one trial; None where the
    trial cannot show a figure (no surface running with course).

    track, heading_ref, attitude : the trial's TrackReference, HeadingReference
    (calibration.swing) and AttitudeTrig (calibration.frames), when the caller compares several
    coefficient sets on it (computed when absent); field : these coefficients' LevelledField on
    the trial's readings (calibration.validation), when the caller has it."""
    heading_ref = heading_reference(trial, coefficients.gps_delay_s, given=heading_ref)  # before the compensation
    if coefficients.current_comp:
        missing = [c for c in coefficients.current_channels if c not in trial.currents]
        if missing:
            raise CalibrationError(f"the coefficients compensate the thruster current of {', '.join(missing)}, "
                                   f"which trial {trial.trial_id} does not log")
        trial = replace(trial, mag=coefficients.compensated_raw(trial.mag, trial.currents))
        coefficients = coefficients.without_current_comp()
    field = field or levelled_field(trial, coefficients, attitude)  # the field once, for the heading and |H|
    err, _ = heading_errors_deg(trial, coefficients, heading_ref, level_nT=field.level_nT)
    ref = track or reference_along_track(trial.time_s, trial.lat_deg, trial.lon_deg)
    total = field.total_nT - ref.total_nT
    return {"heading_rms_deg": float(np.sqrt(np.mean(err**2))) if err.size else None,
            "n_heading_samples": int(err.size), "total_rms_nT": float(np.sqrt(np.mean(total**2)))}


def _water_current(*documents: dict) -> tuple[float, float, int] | None:
    """(north, east [m s⁻¹], version) of the water current the first of the documents whose
    full fit estimated one estimated, or None."""
    for doc in documents:
        quality = doc.get("quality") or {}
        north, east = quality.get("current_north_mps"), quality.get("current_east_mps")
        if isinstance(north, (int, float)) and isinstance(east, (int, float)):
            return float(north), float(east), doc.get("version")
    return None


def course_current_mps(dataset: dict, current) -> tuple[float, float] | None:
    """The water current (north, east) [m s⁻¹] a data set's GPS course is corrected for before
    both versions are measured against it, None for the course as logged (see the module's notes)."""
    if dataset["kind"] == "mission" or current is None:
        return None
    return float(current[0]), float(current[1])


def reference_trial(trial, dataset: dict, current):
    """The trial with the course both versions are measured against (see the module's notes)."""
    corrected_for = course_current_mps(dataset, current)
    if corrected_for is None:
        return trial
    return current_corrected_course(trial, *corrected_for)


@dataclass(frozen=True, eq=False)
class ComparisonTrial:
    """One data set of the comparison as both versions are measured on it: what its samples
    give, whatever the coefficients, computed once for both.

    trial : the TrialData with the course measured against (:func:`reference_trial`)
    current_mps : (north, east) [m s⁻¹] that course is corrected for, None for the course as logged
    track : its IGRF TrackReference (calibration.reference) [nT]
    attitude : its roll and pitch trigonometry (calibration.frames.AttitudeTrig, eq. 23)
    heading_ref : its HeadingReference (calibration.swing) for one GPS delay, None until known
    fields : ((CoefficientSet, LevelledField), ...) — coefficient sets whose calibrated field
        on the trial's readings is known (calibration.validation)

    The run service hands over its own validation target as it measured it (the same course,
    track and attitude, and the field of each model it validated there), so that the
    comparison does not derive them again.
    """

    trial: object
    current_mps: tuple[float, float] | None
    track: TrackReference
    attitude: AttitudeTrig
    heading_ref: HeadingReference | None = None
    fields: tuple = ()

    def field_of(self, coefficients: CoefficientSet) -> LevelledField | None:
        """The known LevelledField of coefficients equal to ``coefficients``, else None."""
        return next((f for known, f in self.fields if known == coefficients), None)

    @classmethod
    def of(cls, trial, dataset: dict, current) -> "ComparisonTrial":
        """A data set's trial as loaded, with its course as the comparison measures it."""
        measured = reference_trial(trial, dataset, current)
        return cls(measured, course_current_mps(dataset, current),
                   reference_along_track(measured.time_s, measured.lat_deg, measured.lon_deg),
                   AttitudeTrig.of_deg(measured.roll_deg, measured.pitch_deg))


def _prepared_for(prepared, dataset: dict, current) -> ComparisonTrial | None:
    """The one of ``prepared`` that is this data set's trial with its course corrected for the same current."""
    wanted = course_current_mps(dataset, current)
    return next((p for p in prepared if p.trial.trial_id == dataset["trial_id"] and p.current_mps == wanted), None)


def _units_of(document: dict) -> str | None:
    return document.get("raw_units")


def comparison_datasets(store, vehicle_id: str, trials: dict, units: str | None) -> list[dict]:
    """The data both versions are evaluated on: the challenger's validation trial (else its
    out-and-back run) and the vehicle's latest mission log in the same units, if any."""
    kind = next(k for k in ("validation", "out_and_back", "calibration") if k in trials)
    sets = [{"trial_id": trials[kind], "kind": kind}]
    missions, _ = store.trials.list(vehicle_id, kind="mission", limit=20)
    for record in missions:  # newest first
        if units is None or stored_units(record.units).fitted_units == units:
            sets.append({"trial_id": record.trial_id, "kind": "mission"})
            break
    return sets


def champion_challenger(store, vehicle_id: str, challenger_document: dict, challenger: CoefficientSet, trials: dict,
                        load_trial, *, tolerance_deg: float, tolerance_nT: float,
                        prepared: tuple[ComparisonTrial, ...] = ()) -> tuple[str, dict | None]:
    """The status of a new version that passed its gates: ``("published", comparison)`` when it
    is not worse than the champion beyond the tolerances, ``("candidate", comparison)`` when it
    is (or nothing could be compared), ``("published", None)`` when the vehicle has no champion.

    Parameters
    ----------
    store : the Store
    vehicle_id : the vehicle
    challenger_document : the new version's document (for its ``raw_units``)
    challenger : its coefficients
    trials : the challenger's trial ids by kind
    load_trial : ``trial_id -> TrialData`` (the flow run's cached reader)
    tolerance_deg : how much worse the heading RMS may be [deg]
    tolerance_nT : how much worse the |H| RMS may be when no heading figure exists [nT]
    prepared : ComparisonTrial of the challenger's own trials as its run measured them; a data
        set uses one when it is that trial with its course corrected for the same current
    """
    champion_doc, unnamed_champion = champion_of(store, vehicle_id, challenger_document)
    if champion_doc is None:
        return "published", None
    levels = document_level(champion_doc), document_level(challenger_document)
    current = _water_current(challenger_document)
    comparison = {"champion_version": int(champion_doc["version"]), "champion_model": champion_doc.get("model"),
                  "challenger_model": challenger.model, "champion_level": levels[0], "challenger_level": levels[1],
                  "tolerance_deg": float(tolerance_deg),
                  "tolerance_nT": float(tolerance_nT),
                  "reference": "GPS course on straight surface running (each version with its own GPS delay), "
                               "corrected for the water current on the challenger's own trials; IGRF intensity "
                               "along the track",
                  "water_current_mps": None if current is None else {"north": current[0], "east": current[1],
                                                                     "from_version": current[2]},
                  "datasets": []}
    try:
        champion = CoefficientSet.from_document(champion_doc)
    except CalibrationError as e:
        champion = None
        comparison["champion_error"] = str(e)
    units_differ = _units_of(champion_doc) not in (None, _units_of(challenger_document))
    for dataset in comparison_datasets(store, vehicle_id, trials, _units_of(challenger_document)):
        row = dict(dataset)
        measured = _prepared_for(prepared, dataset, current) or ComparisonTrial.of(
            load_trial(dataset["trial_id"]), dataset, current)
        trial, track, attitude = measured.trial, measured.track, measured.attitude
        row["course_corrected_for_current"] = measured.current_mps is not None
        # Both versions on the same trial: its track, attitude and surface running once, not per version.
        heading_ref = heading_reference(trial, challenger.gps_delay_s, given=measured.heading_ref)
        row["challenger"] = heading_and_total_rms(trial, challenger, track, heading_ref, attitude,
                                                  measured.field_of(challenger))
        if champion is None or units_differ:
            row["champion"] = None
            row["note"] = ("the champion was fitted on readings in "
                           f"{_units_of(champion_doc)}, this trial is in {_units_of(challenger_document)}"
                           if units_differ else comparison.get("champion_error"))
        else:
            try:
                row["champion"] = heading_and_total_rms(trial, champion, track, heading_ref, attitude,
                                                        measured.field_of(champion))
            except CalibrationError as e:
                row["champion"], row["note"] = None, str(e)
        comparison["datasets"].append(row)
    outcome, summary = decide(comparison["datasets"], tolerance_deg, tolerance_nT, comparison["champion_version"])
    sensors = [(d or {}).get("sensor_id") or "default" for d in (champion_doc, challenger_document)]
    comparison.update(champion_sensor=sensors[0], challenger_sensor=sensors[1])
    if unnamed_champion:  # the unnamed sensor's coefficients may be this magnetometer's: never swap unasked
        outcome, summary = "candidate", (f"made for magnetometer {sensors[1]}, while version "
                                         f"{comparison['champion_version']} in service is for {sensors[0]}: kept as a "
                                         "candidate for an engineer to publish or reject")
    elif level_rank(levels[1]) < level_rank(levels[0]):  # never a lower level over a higher one, unasked
        outcome, summary = "candidate", (f"level {levels[1]} is below the level {levels[0]} of version "
                                         f"{comparison['champion_version']} in service ({summary}): kept as a "
                                         "candidate for an engineer to publish or reject")
    comparison.update(outcome=outcome, summary=summary)
    return outcome, comparison


def champion_of(store, vehicle_id: str, challenger_document: dict) -> tuple[dict | None, bool]:
    """(the champion's document or None, whether it is the unnamed sensor's standing in for a
    named one) of a challenger: the published version of the challenger's sensor (one
    coefficient set per magnetometer, docs/coefficient-document.md "Several magnetometers").

    The first version of a named sensor on a vehicle whose unnamed (``default``) sensor has a
    published version is compared with that one and never published automatically (the unnamed
    sensor may be this very magnetometer, logged before it was named: an engineer decides). The
    first version of a named sensor on a vehicle whose published versions are all for other
    named sensors has no champion (a second compass gets its own series)."""
    sensor = document_sensor_id(challenger_document)
    published = store.versions.published_sensors(vehicle_id)
    if sensor in published:
        return store.versions.latest_published(vehicle_id, sensor), False
    if sensor != DEFAULT_SENSOR and DEFAULT_SENSOR in published:
        return store.versions.latest_published(vehicle_id, DEFAULT_SENSOR), True
    return None, False


def _finite(value) -> bool:
    return value is not None and math.isfinite(value)


def decide(datasets: list[dict], tolerance_deg: float, tolerance_nT: float, champion_version: int
           ) -> tuple[str, str]:
    """('published' | 'candidate', a one-line summary) from the figures of both versions."""
    both = [d for d in datasets if d.get("champion") is not None]
    heading = [d for d in both if _finite(d["champion"]["heading_rms_deg"])
               and _finite(d["challenger"]["heading_rms_deg"])]
    figures, worse = [], []
    if heading:
        for d in heading:
            ch, new = d["champion"]["heading_rms_deg"], d["challenger"]["heading_rms_deg"]
            figures.append(f"{d['kind']} {d['trial_id']}: heading RMS {new:.3f} deg vs {ch:.3f} deg")
            if new > ch + tolerance_deg:
                worse.append(d)
        limit = f"{tolerance_deg:g} deg"
    elif both:
        for d in both:
            ch, new = d["champion"]["total_rms_nT"], d["challenger"]["total_rms_nT"]
            figures.append(f"{d['kind']} {d['trial_id']}: |H| RMS {new:.1f} nT vs {ch:.1f} nT (no GPS course)")
            if new > ch + tolerance_nT:
                worse.append(d)
        limit = f"{tolerance_nT:g} nT"
    else:
        notes = "; ".join(d.get("note") or "" for d in datasets if d.get("note"))
        return "candidate", (f"could not be compared with version {champion_version} in service"
                             + (f" ({notes})" if notes else "") + ": an engineer decides")
    text = "; ".join(figures)
    if worse:
        return "candidate", (f"worse than version {champion_version} in service beyond {limit} ({text}): "
                             "kept as a candidate for an engineer to publish or reject")
    return "published", f"not worse than version {champion_version} beyond {limit} ({text})"


__all__ = ["ComparisonTrial", "champion_challenger", "champion_of", "decide", "heading_and_total_rms",
           "comparison_datasets"]
