"""The run report's thruster-current part (issue 16): which channels were estimated, mₖ with σ,
and the field residual against current before and after the compensation.

The record is read from the run's typed ``full_fit`` step (:class:`calibration.record.FullOutputs`):
its fit's ``current_comp`` (cₖ with σ) and ``current_channels`` (which channels were estimated,
which left out and why), and its coefficients. The axis-aligned model's compensation (the
``estimate_currents`` option) records no step of its own in the run record (its cₖ are in the
``coefficients`` step, without σ), so it has no section here. The figure applies the run's
compensated coefficients to a trial twice — as published, and with the compensation left out
(the bias then holds the field at the nominal current) — and plots ``|H| − |H_IGRF|`` against
each channel's current: a slope before that is flat after is the thrusters' field removed.

May import: calibration, numpy, reports.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.coefficients import CoefficientSet
from calibration.names import FULL
from calibration.record import CoefficientsRecord, CurrentChannelRecord, LeftOutChannel, record_json
from calibration.reference import reference_along_track
from reports import plotting as P
from reports._html import esc, fmt, kv_table, table

#: Name of the figure (``GET .../report/figures/current_residual.png``).
FIGURE_NAME = "current_residual"

#: Samples used for the figure (stride decimation of the under-way samples).
MAX_SAMPLES = 20_000


@dataclass(frozen=True)
class CurrentRecord:
    """What a run recorded about its current channels: the model that compensated them, each
    estimated channel's cₖ [sensor units A⁻¹] with σ, the channels estimated and left out (with
    the reason), the notes, and the model's coefficients (W [nT per sensor unit] for ``full``)."""

    model: str
    channels: tuple[CurrentChannelRecord, ...]
    estimated: tuple[str, ...]
    left_out: tuple[LeftOutChannel, ...]
    notes: tuple[str, ...]
    coefficients: CoefficientsRecord
    W: tuple[tuple[float | None, ...], ...]


def current_record(view) -> CurrentRecord | None:
    """What the run's full fit recorded about current channels (``view``: a
    :class:`reports.run_report.RunView`).

    Returns None when the run had no current channel at all (or no full fit).
    """
    full = view.full_fit
    if full is None:
        return None
    fit, selection = full.fit, full.fit.current_channels
    if selection is None and not fit.current_comp:
        return None
    return CurrentRecord(model=FULL, channels=fit.current_comp,
                         estimated=() if selection is None else selection.estimated,
                         left_out=() if selection is None else selection.left_out,
                         notes=() if selection is None else selection.notes,
                         coefficients=full.coefficients, W=fit.W)


def body_field_per_A(channel: CurrentChannelRecord, coefficients: CoefficientsRecord | None,
                     W=None) -> tuple[list, list]:
    """mₖ [nT A⁻¹] from cₖ [sensor units A⁻¹]: ``W cₖ`` (full) or ``cₖ / s`` (axis-aligned), and its σ
    from σ(cₖ) alone (the calibration's own uncertainty is far smaller) [nT A⁻¹]."""
    c = np.asarray(channel.raw_per_A or [np.nan] * 3, dtype=float)
    sd = np.asarray(channel.sd_raw_per_A or [np.nan] * 3, dtype=float)
    if W is not None:
        w = np.asarray(W, dtype=float)
        return (w @ c).tolist(), np.sqrt((w ** 2) @ (sd ** 2)).tolist()
    scale = coefficients.scale if coefficients is not None and coefficients.scale else (np.nan,) * 3
    s = np.asarray(scale, dtype=float)
    return (c / s).tolist(), (sd / s).tolist()


def residuals_against_current(trial, coefficients: CoefficientsRecord, *, max_samples: int = MAX_SAMPLES) -> dict:
    """|H| − |H_IGRF| [nT] with and without the compensation, and each channel's current [A].

    trial : TrialData with the channels; coefficients : the coefficients with ``current_comp``
    (read as the coefficient document's fields). Samples with a finite field and every current,
    stride-decimated.
    """

    cs = CoefficientSet.from_document(record_json(coefficients))
    names = cs.current_channels
    ok = np.all(np.isfinite(trial.mag), axis=1) & np.isfinite(trial.lat_deg) & np.isfinite(trial.lon_deg)
    for n in names:
        ok &= np.isfinite(trial.currents[n]) if n in trial.currents else False
    idx = np.flatnonzero(ok)
    if idx.size > max_samples:
        idx = idx[:: int(np.ceil(idx.size / max_samples))]
    t = trial.select(idx)
    ref = reference_along_track(t.time_s, t.lat_deg, t.lon_deg).total_nT
    after = np.linalg.norm(cs.field_nT(t.mag, t.currents), axis=1) - ref
    before = np.linalg.norm(cs.without_current_comp().field_nT(t.mag), axis=1) - ref
    return {"currents": {n: np.asarray(t.currents[n], dtype=float) for n in names}, "before": before, "after": after}


def fig_current_residual(series: dict, trial_label: str) -> bytes:
    names = list(series["currents"])
    fig, axes = P.new_figure(1, max(len(names), 1), height_in=3.8, right=P.LEGEND_MARGIN_IN)
    for k, name in enumerate(names):
        ax = axes[0, k]
        i = series["currents"][name]
        pick = P.stride_indices(i.size)
        for key, label, color in (("before", "without", P.COLORS["before"]), ("after", "with", P.COLORS["after"])):
            r = series[key]
            slope = np.polyfit(i, r, 1)[0] if np.ptp(i) > 0 else float("nan")
            rms = float(np.sqrt(np.mean(r ** 2)))
            ax.plot(i[pick], r[pick], ".", ms=1.6, alpha=0.6, color=color,
                    label=f"{label}: RMS {rms:.0f} nT, {slope:.1f} nT/A")
        ax.axhline(0, color="#333", lw=0.6)
        ax.set_xlabel(f"{name} [A]")
        if k == 0:
            ax.set_ylabel("|H| − |H_IGRF| [nT]")
        ax.set_title(f"{trial_label}: field residual against {name}")
    P.legend_outside(axes[0, len(names) - 1], markerscale=5)
    return P.figure_png(fig)


def add_current_figure(add, view, trials: dict) -> None:
    """Add the residual figure through the run report's ``add`` (validation trial, else the run)."""
    rec = current_record(view)
    if rec is None or not rec.channels:
        return
    trial, label = None, ""
    for kind, text in (("validation", "validation trial"), ("out_and_back", "out-and-back run")):
        t = (trials or {}).get(kind)
        t = getattr(t, "trial", t) if t is not None and not hasattr(t, "mag") else t
        if t is not None and getattr(t, "n_samples", 0) > 1 and all(
                c.name in t.currents for c in rec.channels):
            trial, label = t, text
            break
    if trial is None:
        return

    def draw():
        return fig_current_residual(residuals_against_current(trial, rec.coefficients), label)

    add(FIGURE_NAME, "Field residual against thruster current, before and after compensation",
        f"|H| − |H_IGRF| on the {label} against each current channel, with the {esc(rec.model)} model's "
        "coefficients as published (blue) and with the current compensation left out (orange; the bias then "
        "holds the field at the nominal current). A slope in orange that is flat in blue is the thrusters' field, "
        "removed.", draw)


def current_section(view, fig) -> str | None:
    """The HTML of the report's thruster-current section, or None when the run has no current channel."""
    rec = current_record(view)
    if rec is None:
        return None
    out = [kv_table([("model", rec.model),
                     ("channels estimated", ", ".join(rec.estimated) or "none"),
                     ("equation", "raw_c = raw − Σₖ cₖ (Iₖ − I₀ₖ), then the model (docs/thruster-compensation.md)")])]
    rows = []
    for c in rec.channels:
        m, m_sd = body_field_per_A(c, rec.coefficients, rec.W)
        raw, sd = c.raw_per_A, c.sd_raw_per_A or (float("nan"),) * 3
        rows.append([esc(c.name), esc(fmt(c.nominal_a, 2)),
                     esc(", ".join(f"{fmt(a, 3)} ± {fmt(b, 3)}" for a, b in zip(raw, sd))),
                     esc(", ".join(f"{fmt(a, 1)} ± {fmt(b, 2)}" for a, b in zip(m, m_sd)))])
    if rows:
        out.append(table(["channel", "nominal I₀ [A]", "cₖ x, y, z [sensor units/A] ± σ",
                          "mₖ x, y, z [nT/A] ± σ (body frame)"], rows))
    notes = rec.notes or [f"current channel {d.name} not estimated: {d.reason}" for d in rec.left_out]
    if notes:
        out.append("<h3>Channels left out</h3><ul>" + "".join(f"<li>{esc(n)}</li>" for n in notes) + "</ul>")
    out.append(fig(FIGURE_NAME))
    return "".join(out)


__all__ = ["FIGURE_NAME", "CurrentRecord", "current_record", "body_field_per_A", "residuals_against_current",
           "fig_current_residual", "add_current_figure", "current_section"]
