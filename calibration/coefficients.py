"""The coefficients a vehicle applies, and the coefficient document (docs/coefficient-document.md) that carries them.

A vehicle applies them as ``H = (raw − bias) / scale`` per axis (eq. 18) — or, for the
``full`` model, ``H = W · (raw − bias)`` — then the tilt-compensated heading ψ_mag (eq. 7-8)
and the swing correction (eq. 31). A document whose ``model`` is unknown is refused.
With ``current_comp`` (issue 16) the raw reading is first compensated for the thruster
currents, ``raw − Σₖ cₖ (Iₖ − I₀ₖ)`` (calibration/current.py); applying such coefficients
without the currents is refused.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calibration.current import CurrentChannel, compensated_raw, current_comp_from_document
from calibration.document import UnknownModelError, check_coefficient_document  # noqa: F401  (UnknownModelError declared there)
from calibration.errors import CalibrationError
from calibration.frames import heading_mag_rad
from calibration.names import AXIS_ALIGNED, FULL, MODELS, ModelName  # noqa: F401  (declared there)
from calibration.swing import SWING_TERMS, corrected_heading_rad


@dataclass(frozen=True)
class CoefficientSet:
    """Calibration coefficients.

    bias : (3,) [sensor units]; scale : (3,) [sensor units nT⁻¹]; swing_rad : A..E [rad];
    soft_iron : 3×3 W [nT per sensor unit] for the ``full`` model, else None;
    gps_delay_s : the delay used for the swing reference [s];
    current_comp : CurrentChannel per compensated current channel (issue 16), () for none.
    """

    bias: tuple[float, float, float]
    scale: tuple[float, float, float]
    swing_rad: dict = field(default_factory=lambda: {k: 0.0 for k in SWING_TERMS})
    model: str = AXIS_ALIGNED
    soft_iron: tuple | None = None
    gps_delay_s: float = 2.0
    current_comp: tuple = ()

    def __post_init__(self):
        if self.model not in MODELS:
            raise UnknownModelError(f"model {self.model!r} is not one of {', '.join(MODELS)}; refusing to apply it",
                                    field="model")
        if self.model == FULL and self.soft_iron is None:
            raise CalibrationError("the full model needs a 3×3 soft_iron matrix")

    @property
    def current_channels(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.current_comp)

    def without_current_comp(self) -> "CoefficientSet":
        """The same coefficients for readings already compensated for the currents."""
        return CoefficientSet(self.bias, self.scale, dict(self.swing_rad), self.model, self.soft_iron,
                              self.gps_delay_s)

    def compensated_raw(self, raw, currents=None) -> np.ndarray:
        """``raw − Σₖ cₖ (Iₖ − I₀ₖ)`` [sensor units]; raw itself without ``current_comp``.

        currents : channel name → (n,) or scalar [A]; required when ``current_comp`` is set
        (MissingCurrentError names what is missing).
        """
        if not self.current_comp:
            return np.asarray(raw, dtype=float)
        return compensated_raw(raw, {} if currents is None else currents, self.current_comp)

    def field_nT(self, raw, currents=None) -> np.ndarray:
        """Calibrated body-frame field from raw readings (eq. 18 or ``W·(raw − b)``) [nT].

        raw : (n, 3) or (3,) [sensor units]; currents : as :meth:`compensated_raw` [A]
        """
        d = self.compensated_raw(raw, currents) - np.asarray(self.bias, dtype=float)
        if self.model == FULL:
            return d @ np.asarray(self.soft_iron, dtype=float).T
        d /= np.asarray(self.scale, dtype=float)  # (eq. 18), in place: no second array of every sample
        return d

    def heading_mag_deg(self, raw, roll_deg, pitch_deg, currents=None) -> np.ndarray:
        """Tilt-compensated magnetic heading in [0, 360) (eq. 7-8) [deg]."""
        return np.degrees(heading_mag_rad(self.field_nT(raw, currents), np.radians(roll_deg), np.radians(pitch_deg)))

    def heading_deg(self, raw, roll_deg, pitch_deg, currents=None) -> np.ndarray:
        """Swing-corrected true heading in [0, 360) (eq. 31) [deg]."""
        psi_mag = heading_mag_rad(self.field_nT(raw, currents), np.radians(roll_deg), np.radians(pitch_deg))
        return np.mod(np.degrees(corrected_heading_rad(psi_mag, self.swing_rad)), 360.0)

    def with_swing(self, swing_rad: dict, gps_delay_s: float) -> "CoefficientSet":
        return CoefficientSet(self.bias, self.scale, dict(swing_rad), self.model, self.soft_iron, gps_delay_s,
                              self.current_comp)

    def to_document_fields(self) -> dict:
        """The coefficient fields of the coefficient document (docs/coefficient-document.md)."""
        doc = {
            "model": self.model,
            "bias": [float(v) for v in self.bias],
            "scale": [float(v) for v in self.scale],
            "swing_rad": {k: float(self.swing_rad.get(k, 0.0)) for k in SWING_TERMS},
            "gps_delay_s": float(self.gps_delay_s),
        }
        if self.model == FULL:
            doc["soft_iron"] = [[float(v) for v in row] for row in self.soft_iron]
        if self.current_comp:
            doc["current_comp"] = {c.name: c.to_document() for c in self.current_comp}
        return doc

    @classmethod
    def from_document(cls, doc: dict) -> "CoefficientSet":
        """Read the coefficient fields of a coefficient document (docs/coefficient-document.md),
        checked by :func:`calibration.document.check_coefficient_document` (CoefficientDocumentError,
        or UnknownModelError for an unknown model)."""
        check_coefficient_document(doc, strict=True)
        model = doc.get("model", AXIS_ALIGNED)
        bias = tuple(float(v) for v in doc["bias"])
        scale = tuple(float(v) for v in doc["scale"])
        swing = {k: float(doc.get("swing_rad", {}).get(k, 0.0)) for k in SWING_TERMS}
        soft = doc.get("soft_iron")
        soft = tuple(tuple(float(v) for v in row) for row in soft) if soft is not None else None
        comp = current_comp_from_document(doc.get("current_comp"))
        return cls(bias, scale, swing, model, soft, float(doc.get("gps_delay_s", 2.0)), comp)
