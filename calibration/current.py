"""Thruster-current compensation (issue 16): the body-fixed field that grows with the current.

Thrusters, their cables and the battery make a field ``Σₖ mₖ·Iₖ`` in the body frame that
follows the current ``Iₖ`` [A] each channel draws. Seen by the sensor it is a raw offset
``Σₖ cₖ·(Iₖ − I₀ₖ)`` with ``cₖ = K·mₖ`` [sensor units A⁻¹] (K the sensor matrix of docs/method.md §3),
so a reading is compensated *before* the calibration is applied::

    raw_c = raw − Σₖ cₖ · (Iₖ − I₀ₖ)                                      (comp. 1)

``I₀ₖ`` is the channel's nominal current, the median under way on the out-and-back run: the
document's bias is the bias at that current, so a vehicle that does not know the compensation
is still right at cruise current, and wrong only by ``cₖ·(Iₖ − I₀ₖ)``.

This module holds what every model shares: the compensation itself, the channel excitation
check (a channel whose current does not vary enough, or varies only like another channel, is
left out with a note: the data cannot tell its field from the bias), the joint sphere +
compensation fit the paper's axis-aligned model uses as an option, and an ArduPilot
``compassmot``-style estimate (least squares of the field change against current while the
vehicle is held still), used as a comparison in the benchmark.

Imports numpy, scipy and the calibration package only.

References
----------
ArduPilot documentation, "Compass motor interference compensation" (``COMPASS_MOT*``,
``compassmot``): the per-amp offset learned from a throttle ramp with the vehicle still.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

from calibration.errors import CalibrationError, ParameterError, check_positive
from calibration.reasons import ReasonCode

#: A channel whose current varies by less than this (standard deviation over the fitted
#: samples, after removing what the channels already accepted explain) is not estimated [A].
MIN_CURRENT_EXCITATION_A = 0.5

#: Largest plausible current of a channel [A] (the trial contract's limit).
MAX_CURRENT_A = 1000.0


class MissingCurrentError(CalibrationError):
    """The coefficients compensate a current channel that the log does not have."""

    code = ReasonCode.MISSING_CURRENT_CHANNEL


@dataclass(frozen=True)
class CurrentChannel:
    """The compensation of one current channel.

    name : the trial column (``current_a`` or ``current_<name>_a``)
    raw_per_A : 3 floats — cₖ, the raw offset per ampere, sensor axes [sensor units A⁻¹]
    nominal_a : I₀ₖ, the current at which the document's bias holds [A]
    sd_raw_per_A : 3 floats — one-sigma uncertainty of cₖ [sensor units A⁻¹] (NaN: unknown)
    """

    name: str
    raw_per_A: tuple
    nominal_a: float = 0.0
    sd_raw_per_A: tuple = (float("nan"),) * 3

    def to_document(self) -> dict:
        return {"raw_per_A": [float(v) for v in self.raw_per_A], "nominal_a": float(self.nominal_a)}

    def to_dict(self) -> dict:
        return {"name": self.name, **self.to_document(), "sd_raw_per_A": [float(v) for v in self.sd_raw_per_A]}


def current_comp_from_document(value) -> tuple[CurrentChannel, ...]:
    """The channels of a document's ``current_comp`` object (absent or empty: none).

    ``{"current_a": {"raw_per_A": [cx, cy, cz], "nominal_a": 9.0}, ...}``; ``nominal_a``
    absent is 0.
    """
    if value is None:
        return ()
    if not isinstance(value, dict):
        raise CalibrationError(f"coefficient document field current_comp must be an object, got {value!r}")
    out = []
    for name in sorted(value, key=lambda n: (n != "current_a", n)):
        entry = value[name]
        try:
            c = tuple(float(v) for v in entry["raw_per_A"])
            nominal = float(entry.get("nominal_a", 0.0))
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise CalibrationError(f"coefficient document current_comp.{name} is malformed: {e!r}") from e
        if len(c) != 3 or not np.all(np.isfinite(c)) or not np.isfinite(nominal):
            raise CalibrationError(f"coefficient document current_comp.{name} needs 3 finite raw_per_A values "
                                   f"and a finite nominal_a, got {entry!r}")
        out.append(CurrentChannel(name, c, nominal))
    return tuple(out)


def current_offset_raw(currents: dict, channels, n: int) -> np.ndarray:
    """``Σₖ cₖ (Iₖ − I₀ₖ)`` [sensor units], shape (n, 3) (comp. 1).

    currents : channel name → (n,) or scalar current [A]
    channels : CurrentChannel sequence

    Raises MissingCurrentError naming the channels the log lacks.
    """
    missing = [c.name for c in channels if c.name not in currents]
    if missing:
        have = ", ".join(sorted(currents)) or "none"
        raise MissingCurrentError(
            f"the coefficients compensate current channel(s) {', '.join(missing)} but the log has "
            f"{have}: log those columns, or apply coefficients without current_comp")
    off = np.zeros((n, 3))
    for c in channels:
        i = np.broadcast_to(np.asarray(currents[c.name], dtype=float), (n,))
        off += (i - c.nominal_a)[:, None] * np.asarray(c.raw_per_A, dtype=float)[None, :]
    return off


def compensated_raw(raw, currents: dict, channels) -> np.ndarray:
    """``raw − Σₖ cₖ (Iₖ − I₀ₖ)`` [sensor units] (comp. 1); raw of shape (n, 3) or (3,)."""
    r = np.asarray(raw, dtype=float)
    if not channels:
        return r
    r2 = np.atleast_2d(r)
    return (r2 - current_offset_raw(currents, channels, r2.shape[0])).reshape(r.shape)


def compensated_trial(trial, channels):
    """The trial with its magnetometer readings compensated (comp. 1); unchanged without channels."""
    if not channels:
        return trial
    return replace(trial, mag=compensated_raw(trial.mag, trial.currents, channels))


# --------------------------------------------------------------------------------------------
# Which channels the data determine
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ChannelSelection:
    """Result of :func:`select_current_channels`.

    estimated : names of the channels to estimate; left_out : ((name, reason), ...);
    excitation_a : name → the channel's own standard deviation over the samples [A];
    residual_excitation_a : name → what is left of it after the channels accepted before it
        (and a constant) are regressed out [A]
    """

    estimated: tuple
    left_out: tuple
    excitation_a: dict
    residual_excitation_a: dict

    @property
    def notes(self) -> list[str]:
        return [f"current channel {name} not estimated: {why}" for name, why in self.left_out]

    def to_dict(self) -> dict:
        return {"estimated": list(self.estimated), "left_out": [{"name": n, "reason": r} for n, r in self.left_out],
                "excitation_a": dict(self.excitation_a), "residual_excitation_a": dict(self.residual_excitation_a),
                "notes": self.notes}


def select_current_channels(currents: dict, *, min_excitation_a: float = MIN_CURRENT_EXCITATION_A,
                            groups=None) -> ChannelSelection:
    """The current channels the samples can determine, most excited first.

    A channel is estimated when the part of its current that neither a constant (the bias
    absorbs it) nor the channels already accepted explain has a standard deviation of at least
    ``min_excitation_a`` [A]. Samples where any channel is NaN are ignored.

    currents : channel name → (n,) current over the fitted samples [A]
    groups : (n,) labels, optional — one constant per group is regressed out instead of one in
        all (each trial has its own bias, which absorbs a current constant over that trial)
    """
    check_positive("min_excitation_a", min_excitation_a)
    names = list(currents)
    if not names:
        return ChannelSelection((), (), {}, {})
    cols = np.column_stack([np.asarray(currents[k], dtype=float) for k in names])
    ok = np.all(np.isfinite(cols), axis=1)
    cols = cols[ok]
    sd = {k: float(np.std(cols[:, i])) if cols.shape[0] else 0.0 for i, k in enumerate(names)}
    order = sorted(range(len(names)), key=lambda i: -sd[names[i]])
    if groups is None:
        basis = [np.ones(cols.shape[0])]
    else:
        g = np.asarray(groups)[ok]
        basis = [(g == label).astype(float) for label in np.unique(g)]
    accepted, left_out, resid_sd = [], [], {}
    for i in order:
        name = names[i]
        y = cols[:, i]
        if cols.shape[0] < 10:
            resid_sd[name] = 0.0
            left_out.append((name, f"only {cols.shape[0]} samples with every current logged"))
            continue
        a = np.column_stack(basis)
        coef, *_ = np.linalg.lstsq(a, y, rcond=None)
        r = float(np.std(y - a @ coef))
        resid_sd[name] = r
        if r < min_excitation_a:
            why = (f"its current varies by {r:.2f} A (standard deviation within each trial), below the "
                   f"{min_excitation_a} A needed to tell its field from the bias; step its thruster during "
                   "the spin test or change speed on the run")
            if accepted and sd[name] >= min_excitation_a and r < 0.5 * sd[name]:
                why = (f"its current ({sd[name]:.2f} A standard deviation) follows "
                       f"{', '.join(names[j] for j in accepted)} (only {r:.2f} A of it is its own); "
                       "step the channels separately (one thruster at a time) to estimate both")
            left_out.append((name, why))
            continue
        accepted.append(i)
        basis.append(y)
    estimated = tuple(sorted((names[i] for i in accepted), key=lambda n: (n != "current_a", n)))
    return ChannelSelection(estimated, tuple(left_out), sd, resid_sd)


# --------------------------------------------------------------------------------------------
# The axis-aligned model's option: sphere fit with the compensation, jointly
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SphereCurrentFit:
    """Result of :func:`sphere_current_fit`: bias [sensor units], scale [sensor units nT⁻¹],
    the channels (nominal 0 A), the residual RMS of |H| − H0 [nT] and the scipy status."""

    bias: tuple
    scale: tuple
    channels: tuple
    residual_rms_nT: float
    converged: bool


def sphere_current_fit(raw, currents: dict, total_nT: float, *, bias, scale, channel_names,
                       max_samples: int = 20_000) -> SphereCurrentFit:
    """The sphere fit of docs/method.md §4 with the current term: ``|(raw − b − Σ cₖ Iₖ)/s| = H0``.

    Robust (``soft_l1``) non-linear least squares on the spin test, from the plain sphere
    fit's ``bias`` and ``scale``, over b, s and every cₖ, with the covariance of cₖ from the
    Jacobian. Needs the current to vary at several attitudes (thruster steps at several
    headings): |H| sees only the part of cₖ along the field.

    raw : (n, 3) [sensor units]; currents : name → (n,) [A]; total_nT : H0 [nT]
    """
    raw = np.asarray(raw, dtype=float)
    names = tuple(channel_names)
    cur = np.column_stack([np.asarray(currents[k], dtype=float) for k in names]) if names else np.zeros((raw.shape[0], 0))
    ok = np.all(np.isfinite(raw), axis=1) & np.all(np.isfinite(cur), axis=1)
    idx = np.flatnonzero(ok)
    if idx.size > max_samples:
        idx = idx[:: int(np.ceil(idx.size / max_samples))]
    r, i = raw[idx], cur[idx]
    h0 = check_positive("total_nT", total_nT)
    k = len(names)

    def fun(p):
        b, s, c = p[:3], p[3:6], p[6:].reshape(k, 3)
        h = (r - b - i @ c) / s
        return np.linalg.norm(h, axis=1) - h0

    p0 = np.concatenate([np.asarray(bias, dtype=float), np.asarray(scale, dtype=float), np.zeros(3 * k)])
    sigma = max(float(np.std(fun(p0))), 1.0)
    res = least_squares(fun, p0, loss="soft_l1", f_scale=3.0 * sigma, x_scale="jac", method="trf", max_nfev=200)
    if not np.all(res.x[3:6] > 0):
        raise CalibrationError("the sphere fit with current compensation gave a non-positive scale; "
                               "the spin test does not determine it")
    j = res.jac
    resid = res.fun
    dof = max(resid.size - p0.size, 1)
    try:
        cov = np.linalg.pinv(j.T @ j) * float(resid @ resid) / dof
    except np.linalg.LinAlgError:
        cov = np.full((p0.size, p0.size), np.nan)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    c = res.x[6:].reshape(k, 3)
    channels = tuple(CurrentChannel(n, tuple(float(v) for v in c[m]), 0.0,
                                    tuple(float(v) for v in sd[6 + 3 * m: 9 + 3 * m])) for m, n in enumerate(names))
    return SphereCurrentFit(tuple(float(v) for v in res.x[:3]), tuple(float(v) for v in res.x[3:6]), channels,
                            float(np.sqrt(np.mean(resid ** 2))), bool(res.status > 0))


def with_nominal(channels, nominal_a: dict) -> tuple[CurrentChannel, ...]:
    """The channels with their nominal currents set from ``nominal_a`` (name → [A])."""
    return tuple(replace(c, nominal_a=float(nominal_a.get(c.name, c.nominal_a))) for c in channels)


def nominal_currents_a(trial, names, mask=None) -> dict:
    """Median current of each channel over ``mask`` (default: every sample) [A]."""
    out = {}
    for n in names:
        v = np.asarray(trial.currents[n], dtype=float)
        v = v[mask] if mask is not None else v
        v = v[np.isfinite(v)]
        out[n] = float(np.median(v)) if v.size else 0.0
    return out


# --------------------------------------------------------------------------------------------
# ArduPilot compassmot-style estimate
# --------------------------------------------------------------------------------------------

def compassmot_fit(raw, currents: dict, groups, channel_names) -> tuple[CurrentChannel, ...]:
    """Per-amp raw offset from still periods: ``raw = a_g + Σ cₖ Iₖ`` by least squares.

    What ArduPilot's ``compassmot`` does (a throttle ramp with the vehicle held still, the
    field change regressed on the current), with one intercept ``a_g`` per still period so
    several periods (at different headings) can be pooled.

    raw : (n, 3) [sensor units]; currents : name → (n,) [A]; groups : (n,) int — the still
    period of each sample, −1 for samples not used
    """
    raw = np.asarray(raw, dtype=float)
    g = np.asarray(groups)
    names = tuple(channel_names)
    use = (g >= 0) & np.all(np.isfinite(raw), axis=1)
    cur = np.column_stack([np.asarray(currents[k], dtype=float) for k in names])
    use &= np.all(np.isfinite(cur), axis=1)
    labels = np.unique(g[use])
    if labels.size == 0 or not names:
        raise ParameterError("compassmot_fit needs at least one still period and one channel")
    dummies = (g[use][:, None] == labels[None, :]).astype(float)
    a = np.column_stack([dummies, cur[use]])
    coef, *_ = np.linalg.lstsq(a, raw[use], rcond=None)
    c = coef[labels.size:]
    return tuple(CurrentChannel(n, tuple(float(v) for v in c[m]), 0.0) for m, n in enumerate(names))


__all__ = ["MIN_CURRENT_EXCITATION_A", "MAX_CURRENT_A", "MissingCurrentError", "CurrentChannel",
           "ChannelSelection", "SphereCurrentFit", "current_comp_from_document", "current_offset_raw",
           "compensated_raw", "compensated_trial", "select_current_channels", "sphere_current_fit",
           "with_nominal", "nominal_currents_a", "compassmot_fit"]
