"""Pydantic models of the calibration-run record, generated from calibration/record.py.

The API serves ``GET /v1/calibrations/{run_id}`` as :class:`calibration.record.RunRecord`; these
models mirror its dataclasses field by field (same names, JSON aliases, types and defaults), so
the OpenAPI schema lists every field of every step's inputs and outputs, every pass and every
gate — and cannot drift from the record, being made from it. Steps are a union discriminated by
``step``: each step name has its own inputs and outputs (or a refusal).

May import: calibration (types), pydantic, the standard library.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, create_model

from calibration import record as R
from calibration.gates import GateResult
from calibration.reasons import Reason

_MODELS: dict[type, type[BaseModel]] = {}


class _RecordModel(BaseModel):
    model_config = ConfigDict(populate_by_name=True, frozen=True)


# The reasons of the record (calibration.reasons.Reason, calibration.gates.GateResult) have
# hand-written public models with their descriptions; every record type that holds them uses these.

class ReasonPublic(_RecordModel):
    """Why: a stable ``code`` to filter and decide by, a ``message`` for people (may be
    reworded), the measured ``value`` and the ``limit`` it was judged against."""

    code: str = Field(description="Stable code: a gate's (validation_heading_rms …), a back-stepping finding "
                                  "(backstep_implausible_sz …), a refusal (insufficient_excitation …), a drift "
                                  "flag (drift_heading_rms …), or 'legacy' for reasons stored before codes")
    message: str
    value: float | None = None
    limit: float | None = None


class GatePublic(ReasonPublic):
    """One quality gate's outcome (or the refused step's, named after the step)."""

    name: str
    passed: bool
    causes: list[ReasonPublic] = Field(default_factory=list,
                                       description="The back-stepping's findings behind a failed back-stepping gate")


_MODELS[Reason] = ReasonPublic
_MODELS[GateResult] = GatePublic


def model_type(tp):
    """The pydantic field type mirroring a record type."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return record_model(tp)
    if origin in (Union, types.UnionType):
        return Union[tuple(model_type(a) for a in typing.get_args(tp))]
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return list[model_type(args[0])]
        return tuple[tuple(model_type(a) for a in args)]
    if origin is dict:
        key, value = typing.get_args(tp)
        return dict[key, model_type(value)]
    return tp


def _first_line(doc: str | None) -> str | None:
    return None if not doc else doc.strip().split("\n\n")[0].replace("\n", " ")


def record_model(cls) -> type[BaseModel]:
    """The pydantic model of one record dataclass (made once)."""
    if cls in _MODELS:
        return _MODELS[cls]
    hints = typing.get_type_hints(cls)
    fields = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = ...
        fields[f.name] = (model_type(hints[f.name]), Field(default, alias=R.json_name(f)))
    doc = None if cls.__doc__ and cls.__doc__.startswith(cls.__name__ + "(") else _first_line(cls.__doc__)
    _MODELS[cls] = create_model(cls.__name__, __base__=_RecordModel, __doc__=doc, **fields)
    return _MODELS[cls]


def _camel(name: str) -> str:
    return "".join(part.capitalize() for part in name.split("_"))


def step_model(name: str) -> type[BaseModel]:
    """The model of one recorded step: its name, its own inputs and its outputs or a refusal."""
    inputs, outputs = R.STEP_TYPES[name]
    return create_model(
        f"{_camel(name)}StepRecord", __base__=_RecordModel, __doc__=f"The ``{name}`` step as recorded.",
        step=(Literal[name], ...), inputs=(model_type(inputs), ...),
        outputs=(Union[model_type(outputs), record_model(R.StepRefusal)], ...),
        seq=(int | None, None), duration_s=(float | None, None), recorded_at=(str | None, None))


#: One recorded step of any kind, told apart by ``step``.
StepRecordPublic = Annotated[Union[tuple(step_model(n) for n in R.STEP_TYPES)], Field(discriminator="step")]


def run_record_model(extra: dict | None = None) -> type[BaseModel]:
    """The model of :class:`calibration.record.RunRecord`, with ``extra`` fields (name → (type, Field))."""
    hints = typing.get_type_hints(R.RunRecord)
    fields = {}
    for f in dataclasses.fields(R.RunRecord):
        default = f.default if f.default is not dataclasses.MISSING else ...
        tp = list[StepRecordPublic] if f.name == "steps" else model_type(hints[f.name])
        fields[f.name] = (tp, Field(default, alias=R.json_name(f)))
    fields.update(extra or {})
    return create_model("RunDetailPublic", __base__=_RecordModel,
                        __doc__="A calibration run in full: every step, every back-stepping pass, every gate.",
                        **fields)


__all__ = ["record_model", "model_type", "step_model", "StepRecordPublic", "run_record_model"]
