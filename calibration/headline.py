"""The headline of a calibration: the published (chosen) model's validation figures, with the
other model's beside them (issue 15 item 7).

With ``models="both"`` a run fits the paper's axis-aligned model and the joint ``full`` model and
publishes one (:func:`calibration.method.choose_model`). Every summary — the run report's
verdict and cards, the history and fleet pages, the API's run summary — leads with the model
that was published, never with the paper's model by default. The figures are the ones the choice
compared (both models on the same reference); a document without a choice (one model fitted) has
its own validation figures.

Reads plain dicts: a coefficient document (docs/coefficient-document.md)'s ``quality`` (or a run's ``metrics``, which hold the same),
with its ``model_choice`` as :meth:`calibration.method.ModelChoice.to_dict` writes it.

May import: calibration.coefficients (the model names), the standard library.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from calibration.coefficients import AXIS_ALIGNED, FULL


def _num(v) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


@dataclass(frozen=True)
class ModelFigures:
    """One model's validation figures: heading RMS and largest error against the GPS course
    [deg], |H| RMS against IGRF [nT], and whether its gates passed."""

    model: str
    heading_rms_deg: float | None = None
    heading_max_deg: float | None = None
    total_rms_nT: float | None = None
    gates_passed: bool | None = None


@dataclass(frozen=True)
class Headline:
    """The published model's figures first; the other model's (None when only one was fitted)."""

    published: ModelFigures
    other: ModelFigures | None = None

    def to_dict(self) -> dict:
        return {"model": self.published.model, **{k: v for k, v in asdict(self.published).items() if k != "model"},
                "other": None if self.other is None else asdict(self.other)}

    def heading_text(self, digits: int = 2) -> str:
        """``0.73° (full, published; axis-aligned 1.95°)`` — or ``0.51°`` with one model."""
        def deg(v):
            return "n/a" if v is None else f"{v:.{digits}f}°"
        text = deg(self.published.heading_rms_deg)
        if self.other is None:
            return text
        return f"{text} ({self.published.model}, published; {self.other.model} {deg(self.other.heading_rms_deg)})"


def _figures(model: str, d: dict | None) -> ModelFigures | None:
    if not isinstance(d, dict):
        return None
    f = ModelFigures(model, _num(d.get("heading_rms_deg")), _num(d.get("heading_max_deg")),
                     _num(d.get("total_rms_error_nT", d.get("total_rms_nT"))),
                     d.get("gates_passed") if isinstance(d.get("gates_passed"), bool) else None)
    return f if (f.heading_rms_deg, f.heading_max_deg, f.total_rms_nT) != (None, None, None) else None


def headline_from_quality(quality: dict | None) -> Headline | None:
    """The headline of a document's ``quality`` (or a run's ``metrics``); None when it holds no
    validation figures (a refused run, a run still going)."""
    q = quality if isinstance(quality, dict) else {}
    own = ModelFigures(str(q.get("model") or AXIS_ALIGNED), _num(q.get("validation_heading_rms_deg")),
                       _num(q.get("validation_heading_max_deg")),
                       _num(q.get("validation_total_rms_nT", q.get("validation_total_rms_error_nT"))),
                       q.get("gates_passed") if isinstance(q.get("gates_passed"), bool) else None)
    choice = q.get("model_choice") if isinstance(q.get("model_choice"), dict) else {}
    chosen = choice.get("chosen")
    if chosen in (AXIS_ALIGNED, FULL):
        other_name = FULL if chosen == AXIS_ALIGNED else AXIS_ALIGNED
        published = _figures(chosen, choice.get(chosen))
        if published is None:
            published = ModelFigures(chosen, own.heading_rms_deg, own.heading_max_deg, own.total_rms_nT,
                                     own.gates_passed)
        return Headline(published, _figures(other_name, choice.get(other_name)))
    if (own.heading_rms_deg, own.heading_max_deg, own.total_rms_nT) == (None, None, None):
        return None
    return Headline(own)


__all__ = ["ModelFigures", "Headline", "headline_from_quality"]
