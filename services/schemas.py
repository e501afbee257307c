"""The API's schemas, split by direction: ``…Create`` / ``…Request`` come in, ``…Public`` go out.

Every route declares its ``response_model`` from here, so nothing internal (a data path, a
token hash) can leak; lists come in one envelope, :class:`Page` ``{data, count}`` where
``count`` is the total number of matches (not the length of the page).

May import: pydantic (and pydantic_core), calibration.names, calibration.reasons and calibration.document (the document's rules), storage.names, storage.paths and storage.sensors (constants),
services.record_schemas, the standard library.
"""

from __future__ import annotations

import datetime as _dt
from typing import Annotated, Any, Generic, Literal, TypeVar

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, StringConstraints, model_validator
from pydantic_core import PydanticCustomError

from calibration.document import check_coefficient_document
from calibration import record as R
from calibration.names import CALIBRATION_KINDS, LEVELS, TRIAL_KINDS, LevelName
from calibration.reasons import ReasonCode
from services.record_schemas import ReasonPublic, record_model, run_record_model
from storage import paths as _paths
from storage.names import RUN_STATUSES, TOKEN_ROLES, VERSION_STATUSES
from storage.sensors import SENSOR_ID_PATTERN as _SENSOR_ID_PATTERN

T = TypeVar("T")

# The id patterns are storage.paths' (declared once there), anchored for JSON Schema.
VEHICLE_ID_PATTERN = f"^{_paths.VEHICLE_ID_PATTERN.pattern}$"
TRIAL_ID_PATTERN = f"^{_paths.TRIAL_ID_PATTERN.pattern}$"
RUN_ID_PATTERN = f"^{_paths.RUN_ID_PATTERN.pattern}$"
TOKEN_ID_PATTERN = f"^{_paths.TOKEN_ID_PATTERN.pattern}$"

VehicleIdStr = Annotated[str, StringConstraints(pattern=VEHICLE_ID_PATTERN)]
TrialKind = Literal[TRIAL_KINDS]  # type: ignore[valid-type]
RunStatus = Literal[RUN_STATUSES]  # type: ignore[valid-type]
VersionStatus = Literal[VERSION_STATUSES]  # type: ignore[valid-type]
Role = Literal[TOKEN_ROLES]  # type: ignore[valid-type]
#: A calibration level (issue 17): spin < backstep < swing.
Level = Literal[LEVELS]  # type: ignore[valid-type]
SENSOR_ID_PATTERN = f"^{_SENSOR_ID_PATTERN.pattern}$"


def _utc(value: _dt.datetime) -> _dt.datetime:
    """A naive time is UTC; an aware one is converted (refusing ones that overflow in UTC)."""
    if value.tzinfo is None:
        return value.replace(tzinfo=_dt.timezone.utc)
    try:
        return value.astimezone(_dt.timezone.utc)
    except OverflowError as e:
        # pydantic's own coded error: the 422 names it as errors[].type ``time_out_of_range``
        raise PydanticCustomError("time_out_of_range", "time is out of range once converted to UTC") from e


UtcDatetime = Annotated[_dt.datetime, AfterValidator(_utc)]


class _Out(BaseModel):
    model_config = ConfigDict(extra="ignore")


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Page(BaseModel, Generic[T]):
    """One page of a list, and the total number of matches."""

    data: list[T]
    count: int = Field(description="Total number of matches (all pages)")


# ---- problems ------------------------------------------------------------------------------

class FieldError(BaseModel):
    field: str = Field(description="Where: the location joined with dots, e.g. 'query.limit'")
    message: str
    type: str


class ProblemDetails(BaseModel):
    """RFC 9457 problem details (``application/problem+json``), with the refusal's reason."""

    model_config = ConfigDict(extra="allow")
    type: str
    title: str
    status: int
    detail: str
    instance: str | None = None
    code: str = Field(description="The refusal's stable code (unknown_vehicle, token_invalid, body_too_large …)")
    value: float | str | bool | None = Field(default=None, description="The value refused, where there is one")
    limit: float | None = Field(default=None, description="The limit it broke, where there is one (unit: docs/api.md)")
    errors: list[FieldError] | None = Field(default=None, description="Validation errors, one per field")


# ---- reasons -------------------------------------------------------------------------------

# ReasonPublic and GatePublic are the record's own (services.record_schemas): one schema each.


#: The ``reason`` filter of the lists: one stable code.
ReasonFilter = ReasonCode


# ---- coefficients --------------------------------------------------------------------------

class OneSignature(BaseModel):
    alg: Literal["Ed25519"]
    key_id: str = Field(description="First 16 hex digits of SHA-256 of the raw 32-byte public key")
    value: str = Field(description="Base64 of the 64-byte Ed25519 signature over the canonical bytes")


class Signature(OneSignature):
    also: list[OneSignature] | None = Field(None, description="During a key rotation's overlap: the newer key's "
                                                              "signature over the same bytes (issue 25)")


class Publication(BaseModel):
    sequence: int = Field(ge=1, description="This publication's number in the vehicle's monotonic publication "
                                            "sequence: a vehicle refuses a lower one than it accepted (issue 25)")
    published_at: str = Field(description="When it was published (a roll-back is a new publication)")


class CoefficientDocument(BaseModel):
    """The coefficient document (docs/coefficient-document.md) a vehicle applies, signed (see services/signing.py). Richer models
    may add fields (e.g. ``soft_iron`` for ``model: full``)."""

    model_config = ConfigDict(extra="allow")
    vehicle_id: str
    version: int
    status: VersionStatus
    created_at: str
    model: str
    bias: list[float]
    scale: list[float]
    swing_rad: dict[str, float] | None = None
    gps_delay_s: float | None = None
    reference_field: dict[str, Any] | None = None
    quality: dict[str, Any] | None = None
    trials: dict[str, Any] | None = None
    publication: Publication | None = None
    signature: Signature

    @model_validator(mode="before")
    @classmethod
    def _vehicle_can_apply(cls, data):
        # The typed fields above are for the OpenAPI schema; the document's rules are the one
        # validator's (calibration.document), strict unless rejected, as the store applies them.
        if isinstance(data, dict):
            check_coefficient_document(data, strict=data.get("status") != "rejected")
        return data


class PublicKeyPublic(BaseModel):
    alg: Literal["Ed25519"]
    key_id: str
    public_key_pem: str


class SigningKeyPublic(PublicKeyPublic):
    """The primary key (it makes ``signature``) and, in ``keys``, every key in service (a rotation's
    overlap: the newer one signs in ``signature.also``); pin them out of band (`magcal keys public`)."""

    keys: list[PublicKeyPublic] = []


class VersionPublic(_Out):
    vehicle_id: str
    version: int
    sensor_id: str = Field("default", description="The magnetometer the version is for ('default': the vehicle's "
                                                "unnamed sensor)")
    status: VersionStatus
    created_status: VersionStatus | None = Field(None, description="The status the version was created with "
                                                 "(status is its current one)")
    created_at: str | None
    status_changed_at: str | None = None
    run_id: str | None = None
    reasons: list[ReasonPublic] | None = None


class PublishRequest(_In):
    reason: Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=2000)] = Field(
        description="Why this reviewed version may be published despite its gates (audited)")


class RejectRequest(_In):
    reason: Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=2000)] = Field(
        description="Why this candidate is not to be published (audited)")


class MinLevelRequest(_In):
    min_level: Level = Field(description="The lowest level the automatic processing produces: spin < backstep < "
                                         "swing")
    reason: Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=2000)] = Field(
        description="Why (kept with the setting)")


class MinLevelPublic(_Out):
    vehicle_id: str
    min_level: Level
    set_by: str | None = None
    reason: str | None = None
    set_at: str | None = None


class CandidatePublic(_Out):
    vehicle_id: str
    version: int
    sensor_id: str = Field("default", description="The magnetometer the version is for ('default': the vehicle's "
                                                "unnamed sensor)")
    created_at: str | None = None
    comparison: dict[str, Any] | None = None


class ComparisonPublic(_Out):
    vehicle_id: str
    version: int
    sensor_id: str = Field("default", description="The magnetometer the version is for ('default': the vehicle's "
                                                "unnamed sensor)")
    champion_version: int
    outcome: Literal["published", "candidate"]
    tolerance_deg: float
    data: dict[str, Any]
    compared_at: str


class RollbackRequest(_In):
    to_version: int = Field(ge=1, le=2_147_483_647, description="A version that was published before")
    reason: Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=2000)] = Field(
        description="Why (audited)")


class AuditEntryPublic(_Out):
    id: int
    acted_at: str
    actor: str
    action: str
    vehicle_id: str
    version: int
    sensor_id: str = Field("default", description="The magnetometer the version is for ('default': the vehicle's "
                                                "unnamed sensor)")
    previous_version: int | None = None
    reason: str | None = None


# ---- vehicles, trials ----------------------------------------------------------------------

class VehiclePublic(_Out):
    vehicle_id: str
    created_at: str | None


class TrialPublic(_Out):
    trial_id: str
    vehicle_id: str
    kind: str
    start_time: str | None
    end_time: str | None
    n_rows: int
    site_lat_deg: float | None = None
    site_lon_deg: float | None = None
    units: str
    content_sha256: str
    source_name: str
    ingested_at: str | None
    columns_present: list[str]
    metadata: dict[str, Any]
    created: bool = Field(default=False, description="False when the same file was already stored (nothing new)")
    sensor_id: str | None = Field(default=None, description="The magnetometer the trial was logged by (issue 17): "
                                  "--sensor / ?sensor= at ingest, an ArduPilot log's COMPASS_DEV_ID of its compass, "
                                  "else 'default'")


class TrialUploadPublic(TrialPublic):
    """An upload's answer: the first trial it made (the whole file, or an ArduPilot log's first
    compass) and every trial it made, one per compass of an ArduPilot log (issue 17)."""

    trials: list[TrialPublic] = Field(default_factory=list, description="Every trial of the upload, one per compass "
                                      "of an ArduPilot log (instance 0 first; a CSV or Parquet log is one), each with "
                                      "its sensor_id and created")


# ---- calibration runs ----------------------------------------------------------------------

class ModelFiguresPublic(_Out):
    model: str = Field(description="axis-aligned (the paper's) or full")
    heading_rms_deg: float | None = Field(None, description="Validation heading RMS against GPS course [deg]")
    heading_max_deg: float | None = Field(None, description="Validation largest heading error [deg]")
    total_rms_nT: float | None = Field(None, description="Validation |H| RMS against IGRF [nT]")
    gates_passed: bool | None = None


class RunHeadlinePublic(ModelFiguresPublic):
    """The published (chosen) model's validation figures, the other model's beside them."""

    other: ModelFiguresPublic | None = Field(None, description="The model that was not published (runs that fit both)")


class RunPublic(_Out):
    run_id: str
    vehicle_id: str
    status: RunStatus
    inputs: record_model(R.RunInputsRecord) | None = None  # type: ignore[valid-type]
    parameters: record_model(R.RunParameters) | None = None  # type: ignore[valid-type]
    metrics: record_model(R.RunMetrics) | None = None  # type: ignore[valid-type]
    headline: RunHeadlinePublic | None = Field(None, description="The published model's validation figures "
                                                                 "first, the other model's beside them")
    error: str | None = None
    version: int | None = None
    created_at: str | None = None
    finished_at: str | None = None


#: A run in full (:class:`calibration.record.RunRecord`, every field typed, issue 14) with its headline.
RunDetailPublic = run_record_model({"headline": (RunHeadlinePublic | None, Field(
    None, description="The published model's validation figures first, the other model's beside them"))})


class CalibrationCreate(_In):
    trials: dict[Literal[CALIBRATION_KINDS],  # type: ignore[valid-type]
                 Annotated[str, StringConstraints(pattern=TRIAL_ID_PATTERN)]] | None = Field(
        default=None, description="Trial id per kind; default: the vehicle's newest trial of each kind")
    tolerance_nT: float | None = Field(default=None, gt=0, le=1e6, description="Back-stepping tolerance [nT]")
    sensor: Annotated[str, StringConstraints(pattern=SENSOR_ID_PATTERN)] | None = Field(
        default=None, description="Calibrate this magnetometer: the trials not named are its newest (an unnamed "
                                  "trial where it logged none of a kind), as `magcal calibrate --sensor ID`; "
                                  "default: the latest set whatever its sensor")
    level: Level = Field(default=LevelName.SWING.value, description="spin: from the spin test alone (no out-and-back or "
                                                      "validation trial); backstep: plus the out-and-back "
                                                      "corrections, no swing against GPS course; swing: the "
                                                      "whole method (default), as `magcal calibrate --level`")


class CalibrationAccepted(BaseModel):
    vehicle_id: str
    run_id: str = Field(description="The calibration run (or the orchestrator's run) started")
    status: Literal["accepted"] = "accepted"
    level: Level = Field(default=LevelName.SWING.value, description="The level the run calibrates at")


# ---- fleet, history, drift -----------------------------------------------------------------

class FleetEntryPublic(_Out):
    vehicle_id: str
    sensor_id: str = Field("default", description="The magnetometer the version is for ('default': the vehicle's "
                                                "unnamed sensor)")
    current_version: int | None = None
    current_created_at: str | None = None
    current_since: str | None = None
    age_days: float | None = None
    latest_version: int | None = None
    n_versions: int | None = None
    n_trials: int | None = None
    last_trial_end: str | None = None
    validation_heading_rms_deg: float | None = None
    quality: dict[str, Any] | None = None
    last_drift_at: str | None = None
    last_drift_flagged: bool | None = None
    last_drift_reasons: list[ReasonPublic] | None = None
    candidates: list[CandidatePublic] = []
    publication_seq: int | None = Field(None, description="The publication sequence in service (issue 25)")
    fresh_until: str | None = Field(None, description="When the last freshness statement the vehicle fetched "
                                                      "expires (None: never polled)")
    fresh: bool | None = Field(None, description="False: the vehicle holds no unexpired statement for the "
                                                 "publication in service (it is not hearing from the server)")


class HistoryEventPublic(_Out):
    at: str | None
    event: str
    version: int | None = None
    run_id: str | None = None
    trial_id: str | None = None
    actor: str | None = None
    status: str | None = None
    detail: str | None = None


class DriftCheckPublic(_Out):
    id: int
    vehicle_id: str
    trial_id: str
    version: int | None = None
    metrics: dict[str, Any] | None = None
    flagged: bool
    reasons: list[ReasonPublic] | None = None
    checked_at: str | None


# ---- tokens --------------------------------------------------------------------------------

class TokenCreate(_In):
    role: Role
    vehicle_id: VehicleIdStr | None = Field(default=None, description="Required for, and only for, role 'vehicle'")
    label: Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=200)] | None = None


class TokenPublic(_Out):
    token_id: str
    role: Role
    vehicle_id: str | None = None
    label: str | None = None
    created_at: str | None = None
    revoked_at: str | None = None
    active: bool


class TokenCreated(BaseModel):
    token_id: str
    role: Role
    vehicle_id: str | None = None
    label: str | None = None
    secret: str = Field(description="The bearer secret; shown this once, only its hash is stored")


# ---- health --------------------------------------------------------------------------------

class Health(BaseModel):
    status: Literal["ok"] = "ok"


class Ready(BaseModel):
    status: Literal["ready"] = "ready"
    checks: dict[str, str]
