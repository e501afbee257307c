"""Calibration levels (issue 17): how much of the method a coefficient version went through.

- ``spin`` — the spin test only: the spherical fit against the IGRF intensity at the site
  (docs/method.md §4), with what the motion determined per axis (the excitation) and the predicted
  heading σ. For tethered ROVs and vehicles without GPS, which can never run out and back
  under GPS course. No back-stepping, no swing terms.
- ``backstep`` — plus the out-and-back corrections (docs/method.md §6).
- ``swing`` — plus the swinging fit against GPS course (docs/method.md §7): the whole method.

A document without ``level`` (made before levels existed) went through the whole method:
``swing``. Levels are ordered; a vehicle's minimum level for automatic processing and the
vehicle client's lowest accepted level compare by :func:`level_rank`.

May import: numpy, the calibration package.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from calibration.errors import CalibrationError
from calibration.gates import GateResult
from calibration.names import LEVELS
#: The level of the full method, and of every document made before levels existed.
FULL_METHOD_LEVEL = "swing"


class LevelError(CalibrationError, ValueError):
    """An unknown calibration level (code ``invalid_level``)."""

    code = "invalid_level"


def check_level(level) -> str:
    """Return ``level`` if it is one of :data:`LEVELS`, else raise :class:`LevelError`."""
    if level not in LEVELS:
        raise LevelError(f"level must be one of {', '.join(LEVELS)}, got {level!r}")
    return level


def level_rank(level) -> int:
    """0 for ``spin``, 1 for ``backstep``, 2 for ``swing``."""
    return LEVELS.index(check_level(level))


def document_level(document: dict) -> str:
    """The level of a coefficient document (docs/coefficient-document.md) (``swing`` when it has none: made by the full method)."""
    return check_level((document or {}).get("level") or FULL_METHOD_LEVEL)


def predicted_heading_sigma_deg(residual_rms_nT: float, horizontal_nT: float) -> float:
    """Heading σ a spin-level calibration predicts [deg].

    An error δ in the level horizontal field perpendicular to it turns the heading by
    δ / Hh [rad]; the sphere fit's |H| residual RMS stands for δ (it includes the noise and
    every distortion the sphere does not model, which the back-stepping and swing would
    remove). ``residual_rms_nT`` [nT], ``horizontal_nT`` [nT].
    """
    if not (horizontal_nT > 0):
        raise CalibrationError(f"horizontal_nT must be > 0, got {horizontal_nT}")
    return float(math.degrees(residual_rms_nT / horizontal_nT))


@dataclass(frozen=True)
class SpinLevelSettings:
    """Thresholds of the spin level's gates.

    max_sphere_residual_nT : RMS of |H| − H0 on the spin test after the fit [nT]
    min_excitation : the smallest per-axis excitation for an axis to count as determined [-]
    max_predicted_heading_sigma_deg : the predicted heading σ [deg]
    """

    max_sphere_residual_nT: float = 400.0
    min_excitation: float = 0.15
    max_predicted_heading_sigma_deg: float = 1.0


def spin_level_gates(fit, reference, settings: SpinLevelSettings) -> tuple[GateResult, ...]:
    """The gates of a spin-level calibration: the sphere residual, every axis determined by the
    motion, and the predicted heading σ. ``fit`` a :class:`calibration.sphere.SphereFit`,
    ``reference`` the :class:`calibration.reference.ReferenceField` at the site."""
    sigma = predicted_heading_sigma_deg(fit.residual_rms_nT, reference.horizontal_nT)
    weakest = min(fit.excitation)
    axis = "xyz"[list(fit.excitation).index(weakest)]
    return (
        GateResult("sphere_residual", fit.residual_rms_nT <= settings.max_sphere_residual_nT, fit.residual_rms_nT,
                   settings.max_sphere_residual_nT,
                   f"|H| residual after the sphere fit {fit.residual_rms_nT:.1f} nT "
                   f"({'within' if fit.residual_rms_nT <= settings.max_sphere_residual_nT else 'above'} "
                   f"{settings.max_sphere_residual_nT:g} nT)"),
        GateResult("axes_determined", weakest >= settings.min_excitation, weakest, settings.min_excitation,
                   f"weakest axis {axis}: excitation {weakest:.2f} "
                   f"({'at least' if weakest >= settings.min_excitation else 'below'} {settings.min_excitation:g})"),
        GateResult("predicted_heading_sigma", sigma <= settings.max_predicted_heading_sigma_deg, sigma,
                   settings.max_predicted_heading_sigma_deg,
                   f"predicted heading sigma {sigma:.2f} deg from the sphere residual over Hh "
                   f"{reference.horizontal_nT:.0f} nT"),
    )


def spin_level_quality(fit, reference, gates, min_excitation: float) -> dict:
    """The document's ``quality`` of a spin-level calibration."""
    return {
        "level": "spin",
        "sphere_residual_nT": fit.residual_rms_nT,
        "excitation": dict(zip("xyz", fit.excitation)),
        "axes_determined": {a: bool(e >= min_excitation) for a, e in zip("xyz", fit.excitation)},
        "predicted_heading_sigma_deg": predicted_heading_sigma_deg(fit.residual_rms_nT, reference.horizontal_nT),
        "validation_heading_rms_deg": None,
        "not_done": ["backstep", "swing_fit"],
        "note": "spin test only: bias and scale against the IGRF intensity at the site; no out-and-back "
                "correction and no swing against GPS course",
        "gates_passed": all(g.passed for g in gates),
        "gates": [g.to_dict() for g in gates],
    }


__all__ = ["LEVELS", "FULL_METHOD_LEVEL", "LevelError", "check_level", "level_rank", "document_level",
           "predicted_heading_sigma_deg", "SpinLevelSettings", "spin_level_gates", "spin_level_quality"]
