"""The calibration-run record: typed, versioned, the one contract between the layers (issue 14 item 1).

The numerics produce it (every :class:`calibration.method.Step` returns its inputs and outputs
as these types), the store saves it as JSON (:func:`record_json`), the API serves it with a
schema generated from these classes (services/schemas.py), and the reports read it back typed
(:func:`read_run_record`). Every class is a frozen dataclass of plain types — ``float``,
``int``, ``str``, ``bool``, ``None``, tuples, string-keyed dicts and other record classes — so
the record has no numpy in it and every field has one name and one type.

Figures are ``float | None``: the store keeps a non-finite figure (NaN, inf) as ``null``.
A JSON key that is not a Python name is given by the field's ``metadata["json"]`` (the pass's
``return`` leg, the choice's ``axis-aligned`` model).

Versions: :data:`SCHEMA_VERSION` is the one written today. A record written before carries
its version (``schema_version``; records of version 1 have none) and is brought forward by the
numbered upgrades in :data:`UPGRADES` — ``upgrade_v1_to_v2`` and so on — before it is read;
there are no fallbacks in the readers.

May import: the standard library, calibration (types only).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from dataclasses import dataclass, field
from typing import Union

import numpy as np

from calibration.errors import CalibrationError
from calibration.gates import GateResult, GateSettings
from calibration.names import AXIS_ALIGNED, LevelName
from calibration.reasons import Reason, upgrade_gates, upgrade_reasons

#: The version of the record this code writes.
SCHEMA_VERSION = 2

Num = Union[float, None]  # a figure; None where it is not finite


class RecordError(CalibrationError):
    """A run record that does not have the shape of its schema version (code ``run_record_invalid``)."""

    code = "run_record_invalid"


def _json(name: str) -> dict:
    return {"json": name}


# --------------------------------------------------------------------------------------------
# Pieces
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class XYZ:
    """One value per sensor axis."""

    x: Num
    y: Num
    z: Num


@dataclass(frozen=True)
class SwingTerms:
    """The swing terms A..E of eq. 19 [rad]."""

    A: Num = 0.0
    B: Num = 0.0
    C: Num = 0.0
    D: Num = 0.0
    E: Num = 0.0


@dataclass(frozen=True)
class ReferenceRecord:
    """The IGRF field at one place and date (docs/coefficient-document.md ``reference_field``) [nT, deg]."""

    model: str
    lat_deg: Num
    lon_deg: Num
    date: str
    north_nT: Num
    east_nT: Num
    down_nT: Num
    horizontal_nT: Num
    total_nT: Num
    declination_deg: Num
    inclination_deg: Num


@dataclass(frozen=True)
class CurrentCompRecord:
    """A current channel's compensation as the coefficient document has it [sensor units A⁻¹, A]."""

    raw_per_A: tuple[Num, ...]
    nominal_a: Num = 0.0


@dataclass(frozen=True)
class CoefficientsRecord:
    """The coefficient fields of the coefficient document (docs/coefficient-document.md)."""

    model: str
    bias: tuple[Num, ...]
    scale: tuple[Num, ...]
    swing_rad: SwingTerms
    gps_delay_s: Num
    soft_iron: tuple[tuple[Num, ...], ...] | None = None
    current_comp: dict[str, CurrentCompRecord] | None = None


@dataclass(frozen=True)
class TrialIds:
    """The trials of a run, by kind."""

    calibration: str | None = None
    out_and_back: str | None = None
    validation: str | None = None


@dataclass(frozen=True)
class StepRefusal:
    """The outputs of a step the data could not support (or of a refused full fit)."""

    error: str
    error_type: str | None = None


# --------------------------------------------------------------------------------------------
# Step 1: sphere fit (docs/method.md §4)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SphereFitRecord:
    """The spherical fit (eq. 12-17): b [sensor units], s [sensor units nT⁻¹], residual [nT]."""

    bias: tuple[Num, ...]
    scale: tuple[Num, ...]
    field_total_nT: Num
    residual_rms_nT: Num
    excitation: XYZ
    condition_number: Num
    n_samples: int


@dataclass(frozen=True)
class WindowRecord:
    """One column of Table 2: a sphere fit on a sub-window of the spin test [s, nT]."""

    label: str
    t_start_s: Num
    t_end_s: Num
    n_samples: int
    fit: SphereFitRecord | None
    mean_vertical_nT: Num
    mean_horizontal_nT: Num
    mean_total_nT: Num
    score_nT: Num
    error: str | None = None


@dataclass(frozen=True)
class SphereInputs:
    trial_id: str
    min_excitation: Num
    n_samples: int


@dataclass(frozen=True)
class SphereOutputs:
    reference: ReferenceRecord
    fit: SphereFitRecord
    windows: tuple[WindowRecord, ...]


# --------------------------------------------------------------------------------------------
# Step 2: back-stepping (docs/method.md §6)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LegMeansRecord:
    """Means over one leg's steady parts [nT]."""

    horizontal_nT: Num
    vertical_nT: Num
    total_nT: Num
    reference_horizontal_nT: Num
    reference_vertical_nT: Num
    reference_total_nT: Num
    n_samples: int


@dataclass(frozen=True)
class PassRecord:
    """The state after one back-stepping pass (0: the starting coefficients) [nT]."""

    index: int
    bias: tuple[Num, ...]
    scale: tuple[Num, ...]
    outbound: LegMeansRecord
    return_: LegMeansRecord = field(metadata=_json("return"))
    step_nT: Num = None
    horizontal_error_nT: Num = None
    vertical_error_nT: Num = None
    total_error_nT: Num = None
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class BackstepResultRecord:
    bias: tuple[Num, ...]
    scale: tuple[Num, ...]
    converged: bool
    plausible: bool
    reasons: tuple[Reason, ...]
    tolerance_nT: Num
    final_step_nT: Num
    n_passes: int
    passes: tuple[PassRecord, ...]


@dataclass(frozen=True)
class LegsRecord:
    """The legs found: mean headings [deg], samples, and the steady segments (leg, t0 [s], t1 [s])."""

    outbound_heading_deg: Num
    return_heading_deg: Num
    outbound_samples: int
    return_samples: int
    segments: tuple[tuple[str, Num, Num], ...]


@dataclass(frozen=True)
class BackstepInputs:
    trial_id: str
    bias: tuple[Num, ...]
    scale: tuple[Num, ...]
    tolerance_nT: Num
    max_passes: int
    n_samples: int


@dataclass(frozen=True)
class BackstepOutputs:
    reference: ReferenceRecord
    legs: LegsRecord
    result: BackstepResultRecord


# --------------------------------------------------------------------------------------------
# Step 3: swing fit (docs/method.md §7); step 4: validation (docs/method.md §8); step 5: gates
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SwingInputs:
    trial_id: str
    bias: tuple[Num, ...]
    scale: tuple[Num, ...]
    gps_delay_s: Num
    estimate_gps_delay: bool


@dataclass(frozen=True)
class SwingRecord:
    """The swinging fit (eq. 19-20): terms [rad], residual [deg], delay [s]."""

    terms: SwingTerms
    fitted_terms: tuple[str, ...]
    undetermined_terms: tuple[str, ...]
    a_alone_rad: Num
    residual_rms_deg: Num
    n_samples: int
    heading_sectors: int
    gps_delay_s: Num
    delay_estimated: bool
    condition_number: Num


@dataclass(frozen=True)
class SectorRecord:
    """The heading error in one 30° sector [deg]."""

    sector_start_deg: Num
    rms_deg: Num
    max_deg: Num
    n_samples: int


@dataclass(frozen=True)
class ValidationRecord:
    """Validation figures [nT, deg]; None where the trial cannot show them."""

    trial_id: str
    n_samples: int
    total_mean_error_nT: Num
    total_rms_error_nT: Num
    horizontal_mean_error_nT: Num
    vertical_mean_error_nT: Num
    step_nT: Num
    heading_rms_deg: Num
    heading_max_deg: Num
    heading_mean_deg: Num
    n_heading_samples: int
    heading_by_sector: tuple[SectorRecord, ...]


@dataclass(frozen=True)
class ValidationInputs:
    trial_id: str
    separate: bool
    coefficients: CoefficientsRecord


@dataclass(frozen=True)
class GatesInputs:
    """The quality-gate thresholds the run was judged by."""

    settings: GateSettings


# --------------------------------------------------------------------------------------------
# The full model (issue 8) and the choice
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class BlockRecord:
    """Residuals of one data block of the full fit, in its own unit."""

    name: str
    unit: str
    n_samples: int
    sigma: Num
    rms: Num
    median_abs: Num
    outlier_fraction: Num
    correlation: Num


@dataclass(frozen=True)
class CurrentChannelRecord:
    name: str
    raw_per_A: tuple[Num, ...]
    nominal_a: Num
    sd_raw_per_A: tuple[Num, ...]


@dataclass(frozen=True)
class LeftOutChannel:
    name: str
    reason: str


@dataclass(frozen=True)
class ChannelSelectionRecord:
    estimated: tuple[str, ...]
    left_out: tuple[LeftOutChannel, ...]
    excitation_a: dict[str, Num]
    residual_excitation_a: dict[str, Num]
    notes: tuple[str, ...]


@dataclass(frozen=True)
class SigmaSector:
    """A predicted heading standard deviation at one sector's start heading [deg]."""

    sector_start_deg: Num
    sigma_deg: Num


@dataclass(frozen=True)
class FullFitRecord:
    """The joint ``full`` fit: W [nT per sensor unit], biases [sensor units], current [m s⁻¹]."""

    model: str
    W: tuple[tuple[Num, ...], ...]
    bias_at_rest: tuple[Num, ...]
    bias_underway: tuple[Num, ...]
    gps_delay_s: Num
    current_north_mps: Num
    current_east_mps: Num
    site_total_nT: Num
    site_vertical_nT: Num
    blocks: tuple[BlockRecord, ...]
    parameter_names: tuple[str, ...]
    current_comp: tuple[CurrentChannelRecord, ...]
    current_channels: ChannelSelectionRecord | None
    parameter_sd: dict[str, Num]
    covariance: tuple[tuple[Num, ...], ...]
    heading_sigma_by_sector_deg: tuple[SigmaSector, ...]
    heading_noise_by_sector_deg: tuple[SigmaSector, ...]
    swing_fit: SwingRecord | None
    converged: bool
    status: int
    message: str
    nfev: int
    cost: Num
    reference_ned_nT: tuple[Num, ...]
    attitude_sigma_deg: Num
    heading_total_sigma_by_sector_deg: tuple[SigmaSector, ...]


@dataclass(frozen=True)
class FullInputs:
    calibration: str
    out_and_back: str
    validation: str
    separate: bool


@dataclass(frozen=True)
class FullOutputs:
    fit: FullFitRecord
    coefficients: CoefficientsRecord
    validation: ValidationRecord | None
    validation_is_separate: bool
    validation_course_corrected_for_current: bool
    gates: tuple[GateResult, ...]


@dataclass(frozen=True)
class ModelFigures:
    """One model's validation figures on the common reference [deg, nT]."""

    gates_passed: bool | None = None
    heading_rms_deg: Num = None
    heading_max_deg: Num = None
    total_rms_error_nT: Num = None
    n_heading_samples: int | None = None
    heading_by_sector: tuple[SectorRecord, ...] | None = None


@dataclass(frozen=True)
class ChoiceInputs:
    models: str
    validation: str
    separate: bool


@dataclass(frozen=True)
class ChoiceRecord:
    """Which model is published and why, with both models' figures."""

    chosen: str
    reason: str
    models: str
    full_error: str | None
    axis_aligned: ModelFigures | None = field(default=None, metadata=_json(AXIS_ALIGNED))
    full: ModelFigures | None = None


@dataclass(frozen=True)
class CoefficientsInputs:
    trials: TrialIds


# --------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class BlockBrief:
    sigma: Num
    rms: Num
    outlier_fraction: Num
    unit: str


@dataclass(frozen=True)
class RunMetrics:
    """The run's quality figures: the published model's document ``quality`` (the paper's or
    the full model's keys, a spin-level run's), ``failed_step`` of a refused run,
    ``reused_version`` of a repeat."""

    model: str | None = None
    sphere_residual_nT: Num = None
    excitation: XYZ | None = None
    backstep_passes: int | None = None
    backstep_final_step_nT: Num = None
    backstep_converged: bool | None = None
    backstep_plausible: bool | None = None
    swing_residual_deg: Num = None
    swing_fitted_terms: tuple[str, ...] | None = None
    swing_a_alone_rad: Num = None
    full_fit_converged: bool | None = None
    full_fit_nfev: int | None = None
    bias_at_rest: tuple[Num, ...] | None = None
    site_total_nT: Num = None
    site_vertical_nT: Num = None
    current_north_mps: Num = None
    current_east_mps: Num = None
    gps_delay_s: Num = None
    blocks: dict[str, BlockBrief] | None = None
    predicted_heading_sigma_max_deg: Num = None
    predicted_heading_sigma_by_sector_deg: tuple[SigmaSector, ...] | None = None
    validation_course_corrected_for_current: bool | None = None
    current_channels_estimated: tuple[str, ...] | None = None
    current_notes: tuple[str, ...] | None = None
    validation_heading_rms_deg: Num = None
    validation_heading_max_deg: Num = None
    validation_total_rms_nT: Num = None
    gates_passed: bool | None = None
    gates: tuple[GateResult, ...] | None = None
    model_choice: ChoiceRecord | None = None
    failed_step: str | None = None
    reused_version: int | None = None
    # issue 17: a spin-level run's own figures (calibration.levels). The champion/challenger
    # comparison is not a run metric: it is kept with the version (its document's quality and
    # the catalog's version_comparisons).
    level: str | None = None
    heading_validated: bool | None = None  # the backstep level: was the heading checked against GPS course
    axes_determined: dict[str, bool] | None = None
    predicted_heading_sigma_deg: Num = None
    not_done: tuple[str, ...] | None = None
    note: str | None = None


@dataclass(frozen=True)
class SettingsRecord:
    """The numerics' settings of a run (calibration.method.CalibrationSettings' fields) [nT, s]."""

    tolerance_nT: Num = None
    max_passes: int | None = None
    gps_delay_s: Num = None
    estimate_gps_delay: bool | None = None
    min_excitation: Num = None
    swing_max_condition: Num = None
    gates: GateSettings | None = None
    estimate_currents: bool | None = None
    min_current_excitation_a: Num = None


@dataclass(frozen=True)
class RunParameters:
    """What a run was told: the numerics' settings, the models fitted and its input key."""

    settings: SettingsRecord | None = None
    models: str | None = None
    input_key: str | None = None
    level: str | None = None  # issue 17: a spin- or backstep-level run's; the whole method's have none (swing)


@dataclass(frozen=True)
class RunInputsRecord:
    trials: TrialIds


#: Each step's (inputs, outputs) types, by the step's name.
STEP_TYPES: dict[str, tuple[type, type]] = {
    "sphere_fit": (SphereInputs, SphereOutputs),
    "backstep": (BackstepInputs, BackstepOutputs),
    "swing_fit": (SwingInputs, SwingRecord),
    "validation": (ValidationInputs, ValidationRecord),
    "gates": (GatesInputs, tuple[GateResult, ...]),
    "full_fit": (FullInputs, FullOutputs),
    "choose_model": (ChoiceInputs, ChoiceRecord),
    "coefficients": (CoefficientsInputs, CoefficientsRecord),
}


@dataclass(frozen=True)
class StepRecord:
    """One recorded step: its name, order, inputs, outputs (or refusal) and duration [s]."""

    step: str
    inputs: object
    outputs: object
    seq: int | None = None
    duration_s: Num = None
    recorded_at: str | None = None

    @property
    def refused(self) -> bool:
        return isinstance(self.outputs, StepRefusal)


@dataclass(frozen=True)
class RunRecord:
    """A calibration run as the store keeps it: every step, every back-stepping pass, every gate."""

    run_id: str
    vehicle_id: str
    status: str
    schema_version: int = SCHEMA_VERSION
    inputs: RunInputsRecord | None = None
    parameters: RunParameters | None = None
    metrics: RunMetrics | None = None
    steps: tuple[StepRecord, ...] = ()
    passes: tuple[PassRecord, ...] = ()
    gates: tuple[GateResult, ...] = ()
    error: str | None = None
    version: int | None = None
    created_at: str | None = None
    finished_at: str | None = None

    @property
    def level(self) -> str:
        """The run's calibration level (issue 17; calibration.levels): its parameters' (spin- and
        backstep-level runs record it), else its metrics', else ``swing`` (the whole method)."""
        return ((self.parameters.level if self.parameters is not None else None)
                or (self.metrics.level if self.metrics is not None else None) or LevelName.SWING.value)

    def step(self, name: str) -> StepRecord | None:
        """The step of that name (the last one when recorded twice), None when the run has none."""
        found = [s for s in self.steps if s.step == name]
        return found[-1] if found else None

    def outputs(self, name: str):
        """That step's outputs, None when it is missing or was refused."""
        s = self.step(name)
        return None if s is None or s.refused else s.outputs


# --------------------------------------------------------------------------------------------
# JSON, both ways
# --------------------------------------------------------------------------------------------

def json_name(f: dataclasses.Field) -> str:
    return f.metadata.get("json", f.name)


def record_json(value):
    """The JSON-ready form of a record value (dataclasses as objects under their JSON names)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {json_name(f): record_json(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (list, tuple)):
        return [record_json(v) for v in value]
    if isinstance(value, dict):
        return {str(k): record_json(v) for k, v in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


_HINTS: dict[type, dict] = {}


def _hints(cls) -> dict:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def _fail(path: str, message: str):
    raise RecordError(f"run record: {path}: {message}")


def read_as(tp, data, path: str = "record"):
    """``data`` (parsed JSON) read as the record type ``tp``; raises RecordError naming the
    first field that does not fit."""
    origin = typing.get_origin(tp)
    if tp is object or tp is typing.Any:
        return data
    if origin in (Union, types.UnionType):
        options = typing.get_args(tp)
        if data is None:
            if type(None) in options:
                return None
            _fail(path, "is null")
        errors = []
        for option in (o for o in options if o is not type(None)):
            try:
                return read_as(option, data, path)
            except RecordError as e:
                errors.append(str(e))
        _fail(path, "fits none of its types (" + "; ".join(errors) + ")")
    if dataclasses.is_dataclass(tp):
        if not isinstance(data, dict):
            _fail(path, f"is {type(data).__name__}, not an object")
        hints, values = _hints(tp), {}
        known = {json_name(f) for f in dataclasses.fields(tp)}
        unknown = sorted(set(data) - known)
        if unknown:
            _fail(path, f"has fields its schema does not: {', '.join(unknown)}")
        for f in dataclasses.fields(tp):
            key = json_name(f)
            if key in data:
                values[f.name] = read_as(hints[f.name], data[key], f"{path}.{key}")
            elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                _fail(path, f"lacks the field {key!r}")
        try:
            return tp(**values)
        except (TypeError, ValueError) as e:
            _fail(path, str(e))
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(data, (list, tuple)):
            _fail(path, f"is {type(data).__name__}, not a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(read_as(args[0], v, f"{path}[{i}]") for i, v in enumerate(data))
        if len(args) != len(data):
            _fail(path, f"has {len(data)} items, not {len(args)}")
        return tuple(read_as(a, v, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, data)))
    if origin is dict:
        _, value_type = typing.get_args(tp)
        if not isinstance(data, dict):
            _fail(path, f"is {type(data).__name__}, not an object")
        return {str(k): read_as(value_type, v, f"{path}.{k}") for k, v in data.items()}
    if tp is float:
        if isinstance(data, bool) or not isinstance(data, numbers.Real):
            _fail(path, f"is {data!r}, not a number")
        return float(data)
    if tp is int:
        if isinstance(data, bool) or not isinstance(data, numbers.Integral):
            _fail(path, f"is {data!r}, not an integer")
        return int(data)
    if tp is bool:
        if not isinstance(data, (bool, np.bool_)):
            _fail(path, f"is {data!r}, not true/false")
        return bool(data)
    if tp is str:
        if not isinstance(data, str):
            _fail(path, f"is {data!r}, not a string")
        return data
    if tp is type(None):
        if data is not None:
            _fail(path, "is not null")
        return None
    _fail(path, f"has a type the record cannot read: {tp!r}")


def step_record(name: str, inputs, outputs, *, seq=None, duration_s=None, recorded_at=None) -> StepRecord:
    """A step's record from its parsed JSON inputs and outputs (a refusal: ``{"error", ...}``)."""
    if name not in STEP_TYPES:
        _fail(f"steps.{name}", f"is not a step of the method ({', '.join(STEP_TYPES)})")
    in_type, out_type = STEP_TYPES[name]
    path = f"steps.{name}"
    refused = isinstance(outputs, dict) and "error" in outputs
    return StepRecord(name, read_as(in_type, inputs, f"{path}.inputs"),
                      read_as(StepRefusal if refused else out_type, outputs, f"{path}.outputs"),
                      seq, duration_s, recorded_at)


# --------------------------------------------------------------------------------------------
# Versions
# --------------------------------------------------------------------------------------------

def upgrade_v1_to_v2(run: dict) -> dict:
    """A version-1 run record (written before the record was typed: no ``schema_version``)
    in the shape of version 2.

    Version 1 left out what version 2 always has: the ``current_comp`` and ``current_channels``
    of a full fit and the ``notes`` of a back-stepping pass written before the thruster-current
    compensation (issue 16); a validation step that could not be measured as ``null`` outputs;
    and records made in a process (reports of a local result) had no step inputs. Its gates
    (``threshold``, ``reason``) and back-stepping reasons (plain text) had no codes: they are read
    through :func:`calibration.reasons.upgrade_gates` / ``upgrade_reasons`` (code ``legacy``).
    """
    run = dict(run)
    if not isinstance(run.get("steps") or [], list):
        return dict(run, schema_version=2)  # not a record of any version: the reader says why
    # Gates and back-stepping reasons written before reasons had codes (calibration.reasons).
    run = _with_gates_upgraded(run)
    steps = []
    for entry in run.get("steps") or []:
        if not isinstance(entry, dict):
            steps.append(entry)
            continue
        entry = dict(entry)
        outputs = entry.get("outputs")
        if entry.get("step") == "full_fit" and isinstance(outputs, dict) and isinstance(outputs.get("fit"), dict):
            fit = dict(outputs["fit"])
            fit.setdefault("current_comp", [])
            fit.setdefault("current_channels", None)
            entry["outputs"] = dict(outputs, fit=fit)
        if entry.get("step") == "backstep" and isinstance(outputs, dict) and isinstance(outputs.get("result"), dict):
            result = dict(outputs["result"])
            result["passes"] = [dict(p, notes=p.get("notes", [])) for p in result.get("passes") or []]
            if isinstance(result.get("reasons"), list):
                result["reasons"] = [r.to_dict() for r in upgrade_reasons(result["reasons"])]
            entry["outputs"] = dict(outputs, result=result)
        if entry.get("step") == "gates" and isinstance(outputs, list):
            entry["outputs"] = upgrade_gates(outputs)
        steps.append(entry)
    run["steps"] = steps
    if isinstance(run.get("passes"), list):
        run["passes"] = [dict(p, notes=p.get("notes", [])) if isinstance(p, dict) else p for p in run["passes"]]
    run["schema_version"] = 2
    return run


def _with_gates_upgraded(value):
    """``value`` with every list of gate outcomes under a ``gates`` key read through
    :func:`calibration.reasons.upgrade_gates` (settings' ``gates`` are objects, not lists)."""
    if isinstance(value, dict):
        return {k: (upgrade_gates(v) if k == "gates" and isinstance(v, list) and all(isinstance(g, dict) for g in v)
                    else _with_gates_upgraded(v)) for k, v in value.items()}
    if isinstance(value, list):
        return [_with_gates_upgraded(v) for v in value]
    return value


#: ``UPGRADES[n]`` brings a record of version n to version n + 1.
UPGRADES = {1: upgrade_v1_to_v2}


def upgraded(run: dict) -> dict:
    """The run record (parsed JSON) brought to :data:`SCHEMA_VERSION` by the numbered upgrades."""
    if not isinstance(run, dict):
        _fail("run", f"is {type(run).__name__}, not an object")
    version = run.get("schema_version", 1)
    if not isinstance(version, int) or not 1 <= version <= SCHEMA_VERSION:
        _fail("schema_version", f"is {version!r}; this code reads versions 1 to {SCHEMA_VERSION}")
    while version < SCHEMA_VERSION:
        run = UPGRADES[version](run)
        version += 1
    return run


def read_run_record(run: dict) -> RunRecord:
    """A run record as the store returns it (parsed JSON, any version) read as :class:`RunRecord`."""
    if not isinstance(run, dict):
        _fail("run", f"is {type(run).__name__}, not an object")
    run = upgraded(run)
    entries = run.get("steps") or []
    if not isinstance(entries, list) or not all(isinstance(s, dict) for s in entries):
        _fail("run.steps", "is not a list of step objects")
    steps = tuple(step_record(s.get("step"), s.get("inputs"), s.get("outputs"), seq=s.get("seq"),
                              duration_s=s.get("duration_s"), recorded_at=s.get("recorded_at"))
                  for s in entries)
    envelope = {k: v for k, v in run.items() if k not in ("steps", "headline")}
    record = read_as(RunRecord, dict(envelope, steps=[]), "run")
    return dataclasses.replace(record, steps=steps)


__all__ = ["SCHEMA_VERSION", "RunRecord", "StepRecord", "STEP_TYPES", "RecordError", "read_run_record",
           "read_as", "record_json", "step_record", "upgrade_v1_to_v2", "UPGRADES", "upgraded"]
