"""The run report: the paper's figures and tables for one calibration run, as one HTML page.

What an engineer accepts a calibration by: the field magnitude flat across the out-and-back
turn (no step between the legs), Hh and Hz on their reference values, and the heading on the
GPS course. The page shows, in order: the verdict (gates, or the refusal of a step), the key
figures, |H| before and after on the spin test and the out-and-back run (paper Figs. 7-12) with
the back-stepping convergence (Tables 3-6), Hh and Hz in the navigation frame, the heading
against GPS course (Fig. 13) and the heading error against heading with the fitted A..E curve,
the raw and calibrated point clouds, the spin test's sub-window table (Table 2), the
coefficients, every gate, and the validation metrics.

Inputs: ``run`` is the calibration-run record — as the store returns it (parsed JSON of any
schema version, read by :func:`calibration.record.read_run_record`) or already a
:class:`calibration.record.RunRecord` — and the report reads it typed: every step's outputs are
the record's dataclasses (:class:`~calibration.record.SphereOutputs`,
:class:`~calibration.record.BackstepOutputs`, …), the values
:func:`calibration.method.run_record` records. ``document`` is the coefficient document (the
signed JSON document, a dict) and ``trials`` maps trial kind to :class:`calibration.TrialData`.
A rejected run may lack later steps, and a refused step has
:class:`~calibration.record.StepRefusal` outputs; the report draws what exists and puts the
refusal at the top.
"""

from __future__ import annotations

import json
import math
from dataclasses import InitVar, dataclass, field
from functools import cached_property

import matplotlib.patches as mpatches
import numpy as np

from matplotlib.patches import Rectangle
from calibration.coefficients import CoefficientSet
from calibration.frames import heading_mag_rad, level_field_trig
from calibration.full import current_corrected_course
from calibration.gates import GateResult
from calibration.headline import headline_from_quality
from calibration.levels import level_of
from calibration.names import AXIS_ALIGNED, CALIBRATION_KINDS, FULL, LEVELS, SWING_TERMS
from calibration.reasons import Reason, upgrade_gates, upgrade_reasons
from calibration.method import PAPER_STEPS, run_record
from calibration.record import (BackstepOutputs, BackstepResultRecord, ChoiceRecord, CoefficientsRecord, FullOutputs,
                                PassRecord, RecordError, ReferenceRecord, RunRecord, SphereOutputs, StepRefusal,
                                SwingRecord, SwingTerms, ValidationRecord, WindowRecord, read_run_record, record_json)
from calibration.reference import reference_along_track
from calibration.sphere import MIN_EXCITATION, calibrated_field
from calibration.swing import corrected_heading_rad, reference_heading_rad, surface_running_mask, swing_correction_rad
from calibration.validation import heading_errors_deg
from reports import plotting as P
from reports._html import (badge, esc, figure_renderer, finite, fmt, fmt_sig, fmt_time, kv_table, page, status_kind,
                           table, utc_now)
from reports.champion import comparison_html, comparison_of
from reports.current_comp import add_current_figure, current_section

#: The steps a run of the paper's method records (calibration.method.PAPER_STEPS, then the stored
#: coefficients: calibration.record.STEP_TYPES names every step a record may hold).
STEP_NAMES = tuple(step.name for step in PAPER_STEPS) + ("coefficients",)
AXES = ("x", "y", "z")

#: The paper's spin-test attitude envelope (docs/method.md §4, §9) [deg]: drawn for comparison.
PAPER_ROLL_DEG = 55.0
PAPER_PITCH_DEG = 10.0

#: Figure names, in page order (also the names of ``GET .../report/figures/{name}.png``).
FIGURE_NAMES = ("spin_magnitude", "spin_attitude", "out_and_back_magnitude", "convergence",
                "navigation_components", "heading_time", "heading_error", "field_clouds", "validation")
#: Figures of a run that also fitted the ``full`` model (a ``full_fit`` step, issue 8).
MODEL_FIGURE_NAMES = ("model_comparison",)
MODEL_NAMES = (AXIS_ALIGNED, FULL)


# ---------------------------------------------------------------------------------------------
# The run record, read typed (calibration/record.py)
# ---------------------------------------------------------------------------------------------

def run_steps(run: dict) -> dict:
    """The run's typed step outputs by step name (:data:`calibration.record.STEP_TYPES`; a
    refused step's are :class:`~calibration.record.StepRefusal`), read through the typed record
    (a record of an earlier schema version upgraded first; a step recorded twice: the last one
    counts).

    Raises calibration.record.RecordError when the record does not fit its schema."""
    return {s.step: s.outputs for s in read_run_record(run).steps}


def _d(v) -> dict:
    """``v`` when it is a dict, else {} (for the coefficient document, which is a dict)."""
    return v if isinstance(v, dict) else {}


def _vec(v, n=3):
    try:
        arr = [float(x) for x in v]
    except (TypeError, ValueError):
        return None
    return arr if len(arr) == n and all(math.isfinite(x) for x in arr) else None


def _at(values, i: int):
    """``values[i]``, None when the sequence is shorter (one value per axis, where recorded)."""
    return values[i] if len(values) > i else None


def swing_terms_rad(terms: SwingTerms) -> dict:
    """The swing terms A..E [rad] by name, as recorded (None where the record holds no number)."""
    return {"A": terms.A, "B": terms.B, "C": terms.C, "D": terms.D, "E": terms.E}


def document_gates(document: dict | None) -> tuple[GateResult, ...]:
    """The gates of a coefficient document's ``quality`` as gate results (gates written before
    reasons had codes upgraded: calibration.reasons.upgrade_gates)."""
    stored = _d(_d(document).get("quality")).get("gates") or []
    return tuple(GateResult(g["name"], bool(g["passed"]), g.get("value"), g.get("limit"), g["message"], g["code"],
                            tuple(upgrade_reasons(g.get("causes"))))
                 for g in upgrade_gates(x for x in stored if isinstance(x, dict)))


@dataclass(frozen=True)
class ValidationFigures:
    """One model's validation figures as the models section shows them [deg, nT]."""

    heading_rms_deg: float | None = None
    heading_max_deg: float | None = None
    total_rms_error_nT: float | None = None


@dataclass
class RunView:
    """What the report needs from a run, resolved once: the typed run record and its steps'
    typed outputs (None where a step is missing or was refused).

    run : the run record as the store returns it (read by
    :func:`calibration.record.read_run_record`, which raises RecordError when it does not fit
    its schema) or a :class:`calibration.record.RunRecord`; document : the coefficient document
    of the version the run made (a dict); unreadable : trial kind → why its data file cannot be
    read.
    """

    run: InitVar[dict | RunRecord | None]
    document: dict | None = None
    unreadable: dict = field(default_factory=dict)   # trial kind → why its data file cannot be read
    record: RunRecord = field(init=False)

    def __post_init__(self, run):
        self.record = run if isinstance(run, RunRecord) else read_run_record(dict(run or {}))

    # -- identity ---------------------------------------------------------------------------
    @property
    def run_id(self) -> str:
        return self.record.run_id or "(no run id)"

    @property
    def vehicle_id(self) -> str:
        return self.record.vehicle_id or str(_d(self.document).get("vehicle_id") or "(unknown vehicle)")

    @property
    def status(self) -> str:
        return self.record.status or "unknown"

    # -- steps ------------------------------------------------------------------------------
    @property
    def sphere(self) -> SphereOutputs | None:
        """The sphere fit's outputs (step 1)."""
        return self.record.outputs("sphere_fit")

    @property
    def spin_windows(self) -> tuple[WindowRecord, ...]:
        """The sphere fit's sub-window fits (paper Table 2); none without a sphere fit."""
        return () if self.sphere is None else self.sphere.windows

    @property
    def backstep(self) -> BackstepOutputs | None:
        """The back-stepping's outputs (step 2)."""
        return self.record.outputs("backstep")

    @property
    def swing(self) -> SwingRecord | None:
        """The swinging fit (step 3)."""
        return self.record.outputs("swing_fit")

    @property
    def validation(self) -> ValidationRecord | None:
        """The paper's model's validation figures (step 4)."""
        return self.record.outputs("validation")

    @property
    def paper_gates(self) -> tuple[GateResult, ...]:
        """The gates step's outcomes (the paper's model), none when it is missing or refused."""
        return self.record.outputs("gates") or ()

    @property
    def gates(self) -> tuple[GateResult, ...]:
        """The run's gates, else its gates step's, else the document's ``quality.gates``."""
        return self.record.gates or self.paper_gates or document_gates(self.document)

    @property
    def passes(self) -> tuple[PassRecord, ...]:
        """The back-stepping passes: its step's, else the run's (pass 0: the sphere fit)."""
        if self.backstep is not None and self.backstep.result.passes:
            return self.backstep.result.passes
        return self.record.passes

    @property
    def errors(self) -> list[str]:
        """The refusal messages: the run's ``error`` and any refused step's (a step recorded
        twice: its last record)."""
        out = [self.record.error] if self.record.error else []
        for name in dict.fromkeys(s.step for s in self.record.steps):
            if name == "full_fit":  # a refused full fit leaves the paper's model; it does not refuse the run
                continue
            step = self.record.step(name)
            if step.refused and step.outputs.error and step.outputs.error not in out:
                out.append(f"{name}: {step.outputs.error}")
        return out

    @property
    def full_fit(self) -> FullOutputs | None:
        """The ``full_fit`` step's outputs (the fit, its coefficients, validation and gates)."""
        return self.record.outputs("full_fit")

    @property
    def full_fit_refusal(self) -> StepRefusal | None:
        """Why the full fit was refused, None when it was not."""
        step = self.record.step("full_fit")
        return step.outputs if step is not None and step.refused else None

    @property
    def model_choice(self) -> ChoiceRecord | None:
        choice = self.record.outputs("choose_model")
        return choice if choice is not None and choice.chosen else None

    @property
    def compares_models(self) -> bool:
        """Whether the run fitted (or tried to fit) the full model or chose between models."""
        return self.full_fit is not None or self.full_fit_refusal is not None or self.model_choice is not None

    @property
    def headline(self):
        """The published (chosen) model's validation figures, the other model's beside them
        (:class:`calibration.headline.Headline`), or None before any validation.

        calibration.headline reads the document's ``quality`` shape; without a document, the
        run's metrics, which hold the same keys, in their JSON form."""
        quality = _d(_d(self.document).get("quality"))
        metrics = self.record.metrics
        q = dict(quality) if quality else ({} if metrics is None else record_json(metrics))
        if not isinstance(q.get("model_choice"), dict) and self.model_choice is not None:
            q["model_choice"] = record_json(self.model_choice)
        val = self.validation
        chosen = _d(q.get("model_choice")).get("chosen")
        if q.get("validation_heading_rms_deg") is None and val is not None and chosen != FULL:
            q.update(validation_heading_rms_deg=val.heading_rms_deg,
                     validation_heading_max_deg=val.heading_max_deg,
                     validation_total_rms_nT=val.total_rms_error_nT)
        return headline_from_quality(q)

    @property
    def published_model(self) -> str | None:
        """The model this run published (or would have): the choice's, else the document's."""
        if self.model_choice is not None:
            return self.model_choice.chosen
        return _d(self.document).get("model")

    @property
    def headline_gates(self) -> tuple[GateResult, ...]:
        """The gates of the published model: the full model's when it was chosen."""
        if self.published_model == FULL and self.full_fit is not None and self.full_fit.gates:
            return self.full_fit.gates
        return self.gates

    @property
    def _paper_coefficient_step(self) -> CoefficientsRecord | None:
        """The ``coefficients`` step when it holds the paper's model (not the full model's)."""
        c = self.record.outputs("coefficients")
        return None if c is None or c.model == FULL else c

    @property
    def _paper_document(self) -> dict:
        """The coefficient document when it holds the paper's model (not the full model's), else {}."""
        doc = _d(self.document)
        return {} if doc.get("model") == FULL else doc

    # -- coefficients by stage --------------------------------------------------------------
    @property
    def sphere_coefficients(self):
        """(b, s) of the sphere fit, None without one (or with a non-positive scale)."""
        if self.sphere is None:
            return None
        b, s = _vec(self.sphere.fit.bias), _vec(self.sphere.fit.scale)
        return (b, s) if b and s and min(s) > 0 else None

    @property
    def final_coefficients(self):
        """(b, s) of the paper's model: the coefficients step's, else the back-stepping's, else
        the document's (when it is the paper's model); None when none has a positive scale."""
        sources = []
        paper = self._paper_coefficient_step
        if paper is not None:
            sources.append((paper.bias, paper.scale))
        if self.backstep is not None:
            sources.append((self.backstep.result.bias, self.backstep.result.scale))
        doc = self._paper_document
        sources.append((doc.get("bias"), doc.get("scale")))
        for bias, scale in sources:
            b, s = _vec(bias), _vec(scale)
            if b and s and min(s) > 0:
                return b, s
        return None

    @property
    def swing_terms(self) -> dict | None:
        """The paper's model's swing terms A..E [rad] (a term not recorded as a number: 0): the
        coefficients step's, else the swing fit's, else the document's."""
        paper = self._paper_coefficient_step
        if paper is not None:
            terms = swing_terms_rad(paper.swing_rad)
        elif self.swing is not None:
            terms = swing_terms_rad(self.swing.terms)
        else:
            terms = self._paper_document.get("swing_rad")
            if not isinstance(terms, dict) or not terms:
                return None
        return {k: float(terms.get(k) or 0.0) for k in SWING_TERMS}

    @property
    def gps_delay_s(self) -> float:
        """The paper's model's GPS delay [s]: the coefficients step's, else the swing fit's, else
        the document's, else 2 s."""
        paper = self._paper_coefficient_step
        for v in (None if paper is None else paper.gps_delay_s, None if self.swing is None else self.swing.gps_delay_s,
                  self._paper_document.get("gps_delay_s")):
            if finite(v):
                return float(v)
        return 2.0

    @property
    def spin_reference(self) -> ReferenceRecord | None:
        """The IGRF field at the spin site, None without a sphere fit or a finite intensity."""
        if self.sphere is None or not finite(self.sphere.reference.total_nT):
            return None
        return self.sphere.reference

    @property
    def level(self) -> str:
        """The run's calibration level (issue 17): its document's, else its parameters' (a
        refused run), else ``swing`` (the whole method, and every run made before levels)."""
        return _d(self.document).get("level") or self.record.level

    @property
    def _settings(self):
        p = self.record.parameters
        return None if p is None else p.settings

    @property
    def min_excitation(self) -> float:
        """The run's smallest accepted excitation [-] (the sphere step's input, else its settings)."""
        sphere = self.record.step("sphere_fit")
        v = None if sphere is None else sphere.inputs.min_excitation
        if not finite(v) and self._settings is not None:
            v = self._settings.min_excitation
        return float(v) if finite(v) else MIN_EXCITATION

    @property
    def tolerance_nT(self) -> float:
        """The back-stepping tolerance [nT] (its result's, else the run's settings)."""
        v = None if self.backstep is None else self.backstep.result.tolerance_nT
        if not finite(v) and self._settings is not None:
            v = self._settings.tolerance_nT
        return float(v) if finite(v) else 20.0

    @property
    def segments(self) -> list:
        """The legs' steady parts: (leg, t_start [s], t_end [s]); none without the back-stepping."""
        return [] if self.backstep is None else list(self.backstep.legs.segments)

    @property
    def trial_ids(self) -> dict:
        """Trial kind → the trial's id: the run's inputs, else the document's ``trials``."""
        if self.record.inputs is None:
            return _d(_d(self.document).get("trials"))
        t = self.record.inputs.trials
        return {"calibration": t.calibration, "out_and_back": t.out_and_back, "validation": t.validation}


# ---------------------------------------------------------------------------------------------
# Figure data (pure functions; the unit tests check these)
# ---------------------------------------------------------------------------------------------

def _number_or_nan(v) -> float:
    return float(v) if finite(v) else np.nan


def convergence_series(result: BackstepResultRecord | None) -> dict:
    """The back-stepping convergence: per pass (0 = the sphere fit) the return-leg step and
    the leg-mean errors against the reference [nT], and sz, bz [sensor units (nT⁻¹)].

    result : the ``backstep`` step's result (:class:`calibration.record.BackstepResultRecord`),
    None when there is none (empty series, the default tolerance).
    """
    passes = () if result is None else result.passes
    tolerance = None if result is None else result.tolerance_nT
    return {
        "index": np.array([p.index for p in passes], dtype=int),
        "step_nT": np.array([_number_or_nan(p.step_nT) for p in passes], dtype=float),
        "horizontal_error_nT": np.array([_number_or_nan(p.horizontal_error_nT) for p in passes], dtype=float),
        "vertical_error_nT": np.array([_number_or_nan(p.vertical_error_nT) for p in passes], dtype=float),
        "total_error_nT": np.array([_number_or_nan(p.total_error_nT) for p in passes], dtype=float),
        "sz": np.array([_number_or_nan(_at(p.scale, 2)) for p in passes], dtype=float),
        "bz": np.array([_number_or_nan(_at(p.bias, 2)) for p in passes], dtype=float),
        "tolerance_nT": float(tolerance) if finite(tolerance) else 20.0,
    }


def swing_curve_deg(terms: dict, heading_deg) -> np.ndarray:
    """The fitted heading error ``A + B sin ψ + C cos ψ + D sin 2ψ + E cos 2ψ`` (eq. 19) [deg].

    terms : A..E [rad] by name (a term left out: 0); heading_deg : ψ_mag [deg].
    """
    terms = {k: float(terms.get(k) or 0.0) for k in SWING_TERMS}
    return np.degrees(swing_correction_rad(np.radians(np.asarray(heading_deg, dtype=float)), terms))  # (eq. 19)


def table2_rows(windows: tuple[WindowRecord, ...], reference: ReferenceRecord | None) -> tuple[list[str], list[list]]:
    """The paper's Table 2: one column per spin-test sub-window, one row per quantity.

    windows : the sphere step's ``windows``; reference : its ``reference``.
    Returns (column labels, rows), each row ``[quantity, value per window…, reference]`` with
    plain values (floats, str, None); a refused window (no fit) has None for the fit's values.
    """
    windows = list(windows or ())
    labels = [w.label for w in windows]

    def bias(w, i):
        return None if w.fit is None else _at(w.fit.bias, i)

    def scale(w, i):
        return None if w.fit is None else _at(w.fit.scale, i)

    def excitation(w, i):
        return None if w.fit is None else (w.fit.excitation.x, w.fit.excitation.y, w.fit.excitation.z)[i]

    def duration(w):
        return w.t_end_s - w.t_start_s if finite(w.t_end_s) and finite(w.t_start_s) else None

    rows = []
    for i, ax in enumerate(AXES):
        rows.append([f"b{ax} [sensor units]", *[bias(w, i) for w in windows], None])
    for i, ax in enumerate(AXES):
        rows.append([f"s{ax} [sensor units/nT]", *[scale(w, i) for w in windows], None])
    ref_down, ref_horizontal, ref_total = ((None, None, None) if reference is None else
                                           (reference.down_nT, reference.horizontal_nT, reference.total_nT))
    rows.append(["mean Hz^n [nT]", *[w.mean_vertical_nT for w in windows], ref_down])
    rows.append(["mean Hh^n [nT]", *[w.mean_horizontal_nT for w in windows], ref_horizontal])
    rows.append(["mean |H| [nT]", *[w.mean_total_nT for w in windows], ref_total])
    rows.append(["score: RMS vs reference [nT]", *[w.score_nT for w in windows], None])
    rows.append(["|H| residual of the fit [nT]", *[None if w.fit is None else w.fit.residual_rms_nT for w in windows],
                 None])
    for i, ax in enumerate(AXES):
        rows.append([f"excitation {ax} [-]", *[excitation(w, i) for w in windows], None])
    rows.append(["samples", *[w.n_samples for w in windows], None])
    rows.append(["duration [s]", *[duration(w) for w in windows], None])
    rows.append(["refusal", *[w.error for w in windows], None])
    return labels, rows


def attitude_span_deg(values, lo=2.0, hi=98.0) -> tuple[float, float]:
    """The 2nd-98th percentile span of an angle series [deg] (NaN ignored)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan")
    a, b = np.percentile(v, [lo, hi])
    return float(a), float(b)


def _wrap180(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


class TrialSeries:
    """Per-trial quantities computed once at full rate and kept only as what is plotted.

    stages : {label: (bias, scale)} — e.g. "sphere fit" and "final"; reference_nT : a constant
    reference field (the spin site's IGRF) or None (the reference along the track).
    """

    def __init__(self, trial, stages: dict, *, terms: dict | None = None, gps_delay_s: float = 2.0,
                 reference_nT: ReferenceRecord | None = None):
        self.trial = trial
        self.stages = {k: v for k, v in stages.items() if v is not None}
        self.terms = terms
        self.gps_delay_s = gps_delay_s
        self.reference_nT = reference_nT  # a constant reference (spin test) or None (along track)
        self.t, self.unit, self.t0 = P.time_axis(trial.time_s)

    @cached_property
    def track_reference(self):
        """(total, horizontal, down) along the track [nT] at every sample, or constants."""
        n = self.trial.n_samples
        if self.reference_nT is not None:
            r = self.reference_nT
            return (np.full(n, float(r.total_nT)), np.full(n, float(r.horizontal_nT)), np.full(n, float(r.down_nT)))
        tr = reference_along_track(self.trial.time_s, self.trial.lat_deg, self.trial.lon_deg)
        return tr.total_nT, tr.horizontal_nT, tr.down_nT

    @cached_property
    def _reference_lines(self) -> dict:
        total, hh, hz = self.track_reference
        return {k: P.decimate_minmax(self.t, v) for k, v in (("total", total), ("horizontal", hh), ("down", hz))}

    def reference_lines(self) -> dict:
        """Decimated reference H0, Hh, Hz over time [nT]."""
        return self._reference_lines

    @cached_property
    def raw_magnitude(self):
        m = self.trial.mag
        return P.decimate_minmax(self.t, np.sqrt(np.einsum("ij,ij->i", m, m)))

    @cached_property
    def _trig(self):
        roll, pitch = np.radians(self.trial.roll_deg), np.radians(self.trial.pitch_deg)
        return np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)

    @cached_property
    def calibrated(self) -> dict:
        """Per stage: decimated |H|, Hh^n, Hz^n over time, and the full-rate |H| for the step."""
        out = {}
        for label, (b, s) in self.stages.items():
            h_b = calibrated_field(self.trial.mag, b, s)  # (eq. 18)
            total = np.sqrt(np.einsum("ij,ij->i", h_b, h_b))
            lev = level_field_trig(h_b, *self._trig)  # (eq. 23), trigonometry computed once per trial
            del h_b
            hh = np.hypot(lev[:, 0], lev[:, 1])  # (eq. 24)
            hz = lev[:, 2].copy()
            del lev
            out[label] = {"total": P.decimate_minmax(self.t, total), "horizontal": P.decimate_minmax(self.t, hh),
                          "down": P.decimate_minmax(self.t, hz), "_total_full": total}
        return out

    def leg_means(self, segments) -> dict:
        """Per stage and leg: mean of |H| − H0 over the legs' steady parts [nT], and the step."""
        if not segments:
            return {}
        total_ref = self.track_reference[0]
        ts = self.trial.time_s
        masks = {"outbound": np.zeros(ts.size, bool), "return": np.zeros(ts.size, bool)}
        for seg in segments:
            try:
                leg, a, b = str(seg[0]), float(seg[1]), float(seg[2])
            except (TypeError, ValueError, IndexError):
                continue
            key = "return" if leg.startswith("ret") else "outbound"
            lo, hi = np.searchsorted(ts, [a, b], side="left")
            masks[key][lo:hi + 1] = True
        if not masks["outbound"].any() or not masks["return"].any():
            return {}
        out = {}
        for label, c in self.calibrated.items():
            d = c["_total_full"] - total_ref
            o, r = float(d[masks["outbound"]].mean()), float(d[masks["return"]].mean())
            out[label] = {"outbound": o, "return": r, "step": r - o}
        return out

    @cached_property
    def heading(self) -> dict:
        """ψ_mag before the swing fit, ψ after it and the GPS reference [deg]: on stride-decimated
        samples for the time plot, and on every sample of straight surface running for the errors.

        Headings are computed only on those samples; the GPS reference and the surface-running
        mask (which need the whole series) at full rate.
        """
        final = self.stages.get("final")
        if final is None:
            return {}
        b, s = final
        tr = self.trial
        ref = np.mod(np.degrees(reference_heading_rad(tr, self.gps_delay_s)), 360.0)
        used = surface_running_mask(tr) & np.isfinite(ref)
        idx = P.stride_indices(tr.n_samples, P.MAX_SCATTER_POINTS)
        has_ref = np.flatnonzero(np.isfinite(ref))
        ridx = has_ref[P.stride_indices(has_ref.size, P.MAX_SCATTER_POINTS)]
        uall = np.flatnonzero(used)

        def headings(sel):
            psi_mag_rad = heading_mag_rad(calibrated_field(tr.mag[sel], b, s), np.radians(tr.roll_deg[sel]),
                                          np.radians(tr.pitch_deg[sel]))  # (eq. 18, 7-8)
            terms = {k: float(self.terms.get(k) or 0.0) for k in SWING_TERMS} if self.terms else {}
            psi = np.degrees(corrected_heading_rad(psi_mag_rad, terms))  # (eq. 31)
            return np.degrees(psi_mag_rad), psi

        psi_mag_t, psi_t = headings(idx)
        psi_mag_u, psi_u = headings(uall)
        e_before = _wrap180(psi_mag_u - ref[uall])
        e_after = _wrap180(psi_u - ref[uall])
        k = P.stride_indices(uall.size, P.MAX_SCATTER_POINTS)
        return {
            "t": self.t[idx], "psi_mag": psi_mag_t, "psi": psi_t,
            "t_ref": self.t[ridx], "ref": ref[ridx],
            "t_used": self.t[uall[k]], "psi_mag_used": psi_mag_u[k], "psi_used": psi_u[k],
            "err_before": -e_before[k],  # δψ = ψ_ref − ψ_mag (eq. 19)
            "err_after": e_after[k],
            "n_used": int(uall.size),
            "rms_before": float(np.sqrt(np.mean(e_before ** 2))) if uall.size else np.nan,
            "rms_after": float(np.sqrt(np.mean(e_after ** 2))) if uall.size else np.nan,
        }

    def cloud(self, stage: str | None):
        """Stride-decimated field samples: raw [sensor units] (stage None) or calibrated [nT]."""
        idx = P.stride_indices(self.trial.n_samples, P.MAX_SCATTER_POINTS)
        raw = self.trial.mag[idx]
        if stage is None:
            return raw
        b, s = self.stages[stage]
        return calibrated_field(raw, b, s)  # (eq. 18)


# ---------------------------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------------------------

_STAGE_STYLE = {"sphere fit": dict(color=P.COLORS["before"], lw=0.8, alpha=0.9),
                "final": dict(color=P.COLORS["after"], lw=0.8, alpha=0.95)}
_STAGE_LABEL = {"sphere fit": "sphere fit only (step 1)", "final": "final (after back-stepping)"}
_STAGE_SHORT = {"sphere fit": "sphere fit only", "final": "final coefficients"}


def _units(trial) -> str:
    return getattr(trial, "units", None) or "sensor units"


def _title_time(ts: TrialSeries) -> str:
    return fmt_time(ts.t0)


def _shade_phases(ax, windows: tuple[WindowRecord, ...], ts: TrialSeries):
    scale = P.time_scale(ts.unit)
    for k, w in enumerate(windows):
        if w.label == "whole":
            continue
        a, b = w.t_start_s, w.t_end_s
        if not (finite(a) and finite(b)):
            continue
        ax.axvspan((a - ts.t0) / scale, (b - ts.t0) / scale, color="#eef2f7" if k % 2 else "#f7f3ea", lw=0, zorder=0)
        ax.text(((a + b) / 2 - ts.t0) / scale, 0.98, w.label.replace("_", "+"), ha="center",
                va="top", fontsize=7.5, color="#555", transform=ax.get_xaxis_transform())


@P.style
def fig_spin_magnitude(view: RunView, ts: TrialSeries) -> bytes:
    if not ts.stages:  # the sphere fit was refused: only the raw output exists
        fig, axes = P.new_figure(1, 1, height_in=3.2, right=P.LEGEND_MARGIN_IN)
        ax0, ax1 = axes[0, 0], None
    else:
        fig, axes = P.new_figure(2, 1, height_in=5.6, sharex=True, right=P.LEGEND_MARGIN_IN)
        ax0, ax1 = axes[:, 0]
    x, y = ts.raw_magnitude
    ax0.plot(x, y, color=P.COLORS["raw"], lw=0.7, label="raw |Ĥ| (uncalibrated)")
    ax0.set_ylabel(f"raw |Ĥ| [{_units(ts.trial)}]")
    ax0.set_title(f"Spin test: field magnitude before calibration (raw sensor output) — {_title_time(ts)}")
    _shade_phases(ax0, view.spin_windows, ts)
    P.legend_outside(ax0)
    if ax1 is None:
        ax0.set_xlabel(f"time since start of spin test [{ts.unit}]")
        return P.figure_png(fig)
    for label, c in ts.calibrated.items():
        ax1.plot(*c["total"], label=f"|H|, {_STAGE_SHORT[label]}", **_STAGE_STYLE[label])
    ref = ts.reference_lines()["total"]
    ax1.plot(*ref, color=P.COLORS["reference"], ls="--", lw=1.2, label="reference H0 (IGRF)")
    _shade_phases(ax1, view.spin_windows, ts)
    ax1.set_ylabel("|H| [nT]")
    ax1.set_xlabel(f"time since start of spin test [{ts.unit}]")
    ax1.set_title("Spin test: calibrated |H| against the reference intensity H0")
    P.legend_outside(ax1)
    return P.figure_png(fig)


@P.style
def fig_spin_attitude(view: RunView, ts: TrialSeries) -> bytes:
    tr = ts.trial
    fig, axes = P.new_figure(1, 2, height_in=3.6, width_ratios=[3, 1], right=0.3, wgap=2.6)
    ax, axp = axes[0]
    idx = P.stride_indices(tr.n_samples, P.MAX_LINE_POINTS)
    ax.plot(*P.decimate_minmax(ts.t, tr.roll_deg), color="#6a3d9a", lw=0.8, label="roll φ")
    ax.plot(*P.decimate_minmax(ts.t, tr.pitch_deg), color="#b15928", lw=0.8, label="pitch θ")
    for v in (PAPER_ROLL_DEG, -PAPER_ROLL_DEG):
        ax.axhline(v, color="#6a3d9a", ls=":", lw=0.8)
    for v in (PAPER_PITCH_DEG, -PAPER_PITCH_DEG):
        ax.axhline(v, color="#b15928", ls=":", lw=0.8)
    if np.isfinite(tr.yaw_deg).any():
        ax2 = ax.twinx()
        ax2.plot(ts.t[idx], tr.yaw_deg[idx], ".", ms=1, color="#1f78b4", label="yaw ψ (AHRS)")
        ax2.set_ylabel("yaw ψ [deg]")
        ax2.set_ylim(0, 360)
        ax2.grid(False)
        ax2.legend(loc="upper left", bbox_to_anchor=(1.12, 0.62), frameon=False, fontsize=8, markerscale=5)
    ax.set_ylabel("roll, pitch [deg]")
    ax.set_xlabel(f"time since start of spin test [{ts.unit}]")
    ax.set_title("Spin test attitude (dotted: the paper's ±55° roll, ±10° pitch)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.12, 1.0), frameon=False, fontsize=8)
    _shade_phases(ax, view.spin_windows, ts)
    axp.plot(tr.roll_deg[idx], tr.pitch_deg[idx], ".", ms=1.5, color="#444")
    axp.add_patch(Rectangle(
        (-PAPER_ROLL_DEG, -PAPER_PITCH_DEG), 2 * PAPER_ROLL_DEG, 2 * PAPER_PITCH_DEG, fill=False, ls=":",
        color="#c62828", label="paper's envelope"))
    axp.set_xlabel("roll φ [deg]")
    axp.set_ylabel("pitch θ [deg]")
    axp.set_title("Attitude coverage (dotted: paper's)")
    axp.set_ylim(min(-PAPER_PITCH_DEG, axp.get_ylim()[0]) - 2, max(PAPER_PITCH_DEG, axp.get_ylim()[1]) + 2)
    return P.figure_png(fig)


@P.style
def fig_out_and_back_magnitude(view: RunView, ts: TrialSeries) -> bytes:
    fig, axes = P.new_figure(2, 1, height_in=6.0, sharex=True, height_ratios=[1, 2], right=P.LEGEND_MARGIN_IN)
    ax0, ax1 = axes[:, 0]
    scale = P.time_scale(ts.unit)
    ax0.plot(*ts.raw_magnitude, color=P.COLORS["raw"], lw=0.7, label="raw |Ĥ| (uncalibrated)")
    ax0.set_ylabel(f"raw |Ĥ| [{_units(ts.trial)}]")
    ax0.set_title(f"Out-and-back run: field magnitude before calibration — {_title_time(ts)}")
    P.legend_outside(ax0)
    P.shade_segments(ax1, view.segments, scale, ts.t0)
    for label, c in ts.calibrated.items():
        ax1.plot(*c["total"], label=f"|H|, {_STAGE_SHORT[label]}", **_STAGE_STYLE[label])
    ax1.plot(*ts.reference_lines()["total"], color=P.COLORS["reference"], ls="--", lw=1.2,
             label="reference H0 (IGRF, along track)")
    means = ts.leg_means(view.segments)
    if means:
        text = "\n".join(f"{_STAGE_LABEL[k]}: return − outbound step {fmt(v['step'])} nT" for k, v in means.items())
        ax1.text(0.01, 0.02, text, transform=ax1.transAxes, fontsize=8.5, va="bottom",
                 bbox=dict(boxstyle="round", fc="white", ec="#999", alpha=0.9))
    # Zoom on the calibrated band: the reference ± a margin covering the stages' leg means.
    total_ref = ts.reference_lines()["total"][1]
    if np.isfinite(total_ref).any():
        centre = float(np.nanmedian(total_ref))
        spread = max([abs(v["outbound"]) for v in means.values()] + [abs(v["return"]) for v in means.values()]
                     + [200.0]) if means else 1500.0
        lo = min(float(np.nanmin(total_ref)), centre - 4 * spread)
        hi = max(float(np.nanmax(total_ref)), centre + 4 * spread)
        ax1.set_ylim(lo, hi)
    ax1.set_ylabel("|H| [nT]")
    ax1.set_xlabel(f"time since start of run [{ts.unit}]")
    ax1.set_title("Out-and-back run: |H| before and after back-stepping against H0 (flat across the turn)")
    P.legend_outside(ax1)
    return P.figure_png(fig)


@P.style
def fig_convergence(view: RunView) -> bytes:
    c = convergence_series(None if view.backstep is None else view.backstep.result)
    fig, axes = P.new_figure(1, 3, height_in=3.6, right=0.85, wgap=0.85)
    ax0, ax1, ax2 = axes[0]
    i, tol = c["index"], c["tolerance_nT"]
    ax0.axhspan(-tol, tol, color="#e3f1e3", label=f"tolerance ±{tol:g} nT")
    ax0.plot(i, c["step_nT"], "o-", color=P.COLORS["after"], label="return − outbound step")
    ax0.axhline(0, color="#333", lw=0.6)
    for k, v in zip(i, c["step_nT"]):
        if np.isfinite(v):
            ax0.annotate(f"{v:.0f}", (k, v), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax0.set_xlabel("back-stepping pass (0 = sphere fit)")
    ax0.set_ylabel("|H| step between the legs [nT]")
    ax0.set_title("Convergence: return-leg step per pass")
    ax0.legend(loc="upper right")
    for key, lab, col in (("horizontal_error_nT", "Hh − Hh_ref", "#1b9e77"), ("vertical_error_nT", "Hz − Hz_ref", "#d95f02"),
                          ("total_error_nT", "|H| − H0", "#7570b3")):
        ax1.plot(i, c[key], "o-", color=col, label=lab)
    ax1.axhline(0, color="#333", lw=0.6)
    ax1.set_xlabel("back-stepping pass")
    ax1.set_ylabel("leg-mean error [nT]")
    ax1.set_title("Leg means against the reference")
    ax1.legend(loc="upper right")
    ax2.plot(i, c["sz"], "s-", color="#b15928", label="sz")
    ax2.set_xlabel("back-stepping pass")
    ax2.set_ylabel("sz [sensor units/nT]", color="#b15928")
    ax3 = ax2.twinx()
    ax3.plot(i, c["bz"], "^-", color="#6a3d9a", label="bz")
    ax3.set_ylabel("bz [sensor units]", color="#6a3d9a")
    ax3.grid(False)
    ax2.set_title("Vertical coefficients per pass")
    h1, l1 = ax2.get_legend_handles_labels()
    h2, l2 = ax3.get_legend_handles_labels()
    ax2.legend(h1 + h2, l1 + l2, loc="center right")
    for ax in (ax0, ax1, ax2):
        ax.set_xticks(i)
    return P.figure_png(fig)


@P.style
def fig_navigation_components(view: RunView, spin: TrialSeries | None, oab: TrialSeries | None) -> bytes:
    cols = [(n, ts) for n, ts in (("spin test", spin), ("out-and-back run", oab)) if ts is not None]
    fig, axes = P.new_figure(2, len(cols), height_in=6.3, hgap=0.75, top=0.75)
    for j, (name, ts) in enumerate(cols):
        refs = ts.reference_lines()
        for r, (key, sym) in enumerate((("horizontal", "Hh^n"), ("down", "Hz^n"))):
            ax = axes[r, j]
            if name.startswith("out"):
                P.shade_segments(ax, view.segments, P.time_scale(ts.unit), ts.t0)
            for label, c in ts.calibrated.items():
                ax.plot(*c[key], label=f"{sym}, {_STAGE_LABEL[label]}", **_STAGE_STYLE[label])
            ax.plot(*refs[key], color=P.COLORS["reference"], ls="--", lw=1.2,
                    label=f"reference {'Hh' if key == 'horizontal' else 'Hz'} (IGRF)")
            rv = refs[key][1]
            if np.isfinite(rv).any():
                c0 = float(np.nanmedian(rv))
                ax.set_ylim(c0 - 2500, c0 + 2500)
            ax.set_ylabel(f"{sym} [nT]")
            ax.set_title(f"{name}: {'horizontal' if key == 'horizontal' else 'vertical'} field {sym} vs reference")
            if r == 1:
                ax.set_xlabel(f"time since start [{ts.unit}]")
    handles, labels = axes[0, len(cols) - 1].get_legend_handles_labels()
    labels = [lab.replace("Hh^n, ", "") for lab in labels]
    labels = [lab.replace("reference Hh (IGRF)", "reference (IGRF)") for lab in labels]
    fig.legend(handles, labels, loc="upper center", ncol=len(labels), frameon=False, fontsize=8.5)
    return P.figure_png(fig)


@P.style
def fig_heading_time(view: RunView, ts: TrialSeries) -> bytes:
    h = ts.heading
    fig, axes = P.new_figure(2, 1, height_in=6.2, sharex=True, height_ratios=[3, 2], right=P.LEGEND_MARGIN_IN)
    ax0, ax1 = axes[:, 0]
    ax0.plot(h["t"], h["psi_mag"], ".", ms=1.2, color=P.COLORS["before"], label="ψ_mag, before the swing fit")
    ax0.plot(h["t"], h["psi"], ".", ms=1.2, color=P.COLORS["after"], label="ψ, after the swing fit (eq. 31)")
    ax0.plot(h["t_ref"], h["ref"], ".", ms=2.0, color=P.COLORS["gps"],
             label=f"GPS course, advanced by the {ts.gps_delay_s:g} s delay")
    ax0.set_ylim(0, 360)
    ax0.set_yticks(range(0, 361, 45))
    ax0.set_ylabel("heading [deg from north]")
    ax0.set_title(f"Heading before and after the swinging fit vs GPS course (Fig. 13) — {_title_time(ts)}")
    P.legend_outside(ax0)
    ax1.axhline(0, color="#333", lw=0.6)
    ax1.plot(h["t_used"], -h["err_before"], ".", ms=1.5, color=P.COLORS["before"],
             label=f"ψ_mag − GPS (RMS {fmt(h['rms_before'], 2)}°)")
    ax1.plot(h["t_used"], h["err_after"], ".", ms=1.5, color=P.COLORS["after"],
             label=f"ψ − GPS (RMS {fmt(h['rms_after'], 2)}°)")
    ax1.set_ylabel("heading − GPS course [deg]")
    ax1.set_xlabel(f"time since start of run [{ts.unit}]")
    ax1.set_title(f"Heading error on straight surface running ({h['n_used']} samples)")
    P.legend_outside(ax1)
    return P.figure_png(fig)


@P.style
def fig_heading_error(view: RunView, ts: TrialSeries, val: TrialSeries | None) -> bytes:
    h = ts.heading
    terms = view.swing_terms or {}
    n = 3 if val is not None and val.heading else 2
    fig, axes = P.new_figure(1, n, height_in=3.9, wgap=0.75)
    ax0, ax1 = axes[0, 0], axes[0, 1]
    grid = np.linspace(0, 360, 361)
    ax0.plot(h["psi_mag_used"], h["err_before"], ".", ms=1.5, color="#999", label="δψ = ψ_GPS − ψ_mag")
    swing = view.swing
    fitted = (swing.fitted_terms if swing is not None else ()) or SWING_TERMS
    ax0.plot(grid, swing_curve_deg(terms, grid), color=P.COLORS["fail"], lw=1.8,
             label=f"fitted curve, eq. 19 ({', '.join(fitted)})")
    a_alone = None if swing is None else swing.a_alone_rad
    if finite(a_alone):
        ax0.axhline(math.degrees(a_alone), color="#555", ls=":", label=f"A fitted alone {math.degrees(a_alone):.2f}°")
    ax0.set_xlim(0, 360)
    ax0.set_xticks(range(0, 361, 45))
    ax0.set_xlabel("magnetic heading ψ_mag [deg]")
    ax0.set_ylabel("heading error δψ [deg]")
    ax0.set_title("Swinging fit: heading error against heading (eq. 19)")
    ax0.legend(loc="lower left", fontsize=7.5, markerscale=5, framealpha=0.85)
    ax1.axhline(0, color="#333", lw=0.6)
    ax1.plot(h["psi_used"], h["err_after"], ".", ms=1.5, color=P.COLORS["after"], label="ψ − ψ_GPS")
    ax1.set_xlim(0, 360)
    ax1.set_xticks(range(0, 361, 45))
    ax1.set_xlabel("corrected heading ψ [deg]")
    ax1.set_ylabel("residual heading error [deg]")
    ax1.set_title(f"Residual after the fit (RMS {fmt(h['rms_after'], 2)}°)")
    ax1.legend(loc="lower left", markerscale=5, framealpha=0.85)
    if n == 3:
        v = val.heading
        ax2 = axes[0, 2]
        ax2.axhline(0, color="#333", lw=0.6)
        ax2.plot(v["psi_used"], v["err_after"], ".", ms=1.5, color="#1b9e3a", label="ψ − ψ_GPS, validation trial")
        ax2.set_xlim(0, 360)
        ax2.set_xticks(range(0, 361, 45))
        ax2.set_xlabel("corrected heading ψ [deg]")
        ax2.set_ylabel("heading error [deg]")
        ax2.set_title(f"Validation trial: heading − GPS (RMS {fmt(v['rms_after'], 2)}°)")
        ax2.legend(loc="lower left", markerscale=5, framealpha=0.85)
    return P.figure_png(fig)


@P.style
def fig_field_clouds(view: RunView, spin: TrialSeries | None, oab: TrialSeries | None) -> bytes:
    stage = "final" if any("final" in t.stages for t in (spin, oab) if t is not None) else (
        "sphere fit" if any("sphere fit" in t.stages for t in (spin, oab) if t is not None) else None)
    rows = 2 if stage else 1
    fig, axes = P.new_figure(rows, 3, height_in=3.9 * rows + 0.3, left=0.95, wgap=1.0, hgap=0.75, top=0.75)
    planes = ((0, 1), (0, 2), (1, 2))
    h0 = np.nan if view.spin_reference is None else float(view.spin_reference.total_nT)
    coeff = view.final_coefficients or view.sphere_coefficients
    for j, (a, b) in enumerate(planes):
        for r in range(rows):
            ax = axes[r, j]
            st = None if r == 0 else stage
            for name, ts, col in (("out-and-back run", oab, "#9ecae1"), ("spin test", spin, "#e6550d")):
                if ts is None or (st is not None and st not in ts.stages):
                    continue
                pts = ts.cloud(st)
                ax.plot(pts[:, a], pts[:, b], ".", ms=1.4, color=col, alpha=0.7, label=name)
            if r == 0:
                units = _units((spin or oab).trial)
                if coeff is not None and np.isfinite(h0):
                    bias, scale = coeff
                    ax.add_patch(mpatches.Ellipse((bias[a], bias[b]), 2 * scale[a] * h0, 2 * scale[b] * h0, fill=False,
                                                  ls="--", color="#111", lw=1, label="fitted ellipsoid section"))
                ax.set_xlabel(f"raw {AXES[a]} [{units}]")
                ax.set_ylabel(f"raw {AXES[b]} [{units}]")
                ax.set_title(f"raw field, {AXES[a]}-{AXES[b]} plane")
            else:
                if np.isfinite(h0):
                    ax.add_patch(mpatches.Circle((0, 0), h0, fill=False, ls="--", color="#111", lw=1,
                                                 label=f"sphere |H| = H0 ({h0:,.0f} nT)"))
                ax.set_xlabel(f"H{AXES[a]} [nT]")
                ax.set_ylabel(f"H{AXES[b]} [nT]")
                ax.set_title(f"calibrated field ({stage}), {AXES[a]}-{AXES[b]} plane")
            ax.set_aspect("equal", adjustable="datalim")
            P.fewer_ticks(ax, 5)
    seen = {}
    for ax in axes.flat:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(lab, h)
    fig.legend(list(seen.values()), list(seen.keys()), loc="upper center", ncol=len(seen), frameon=False,
               fontsize=8.5, markerscale=5)
    return P.figure_png(fig)


@P.style
def fig_validation(view: RunView, ts: TrialSeries) -> bytes:
    fig, axes = P.new_figure(2, 1, height_in=5.4, sharex=True, right=P.LEGEND_MARGIN_IN)
    ax0, ax1 = axes[:, 0]
    for label, c in ts.calibrated.items():
        ax0.plot(*c["total"], label=f"|H|, {_STAGE_SHORT[label]}", **_STAGE_STYLE[label])
    ax0.plot(*ts.reference_lines()["total"], color=P.COLORS["reference"], ls="--", lw=1.2, label="reference H0 (IGRF)")
    ref = ts.reference_lines()["total"][1]
    if np.isfinite(ref).any():
        c0 = float(np.nanmedian(ref))
        ax0.set_ylim(c0 - 2500, c0 + 2500)
    ax0.set_ylabel("|H| [nT]")
    ax0.set_title(f"Validation trial {ts.trial.trial_id or ''}: |H| against H0 — {_title_time(ts)}")
    P.legend_outside(ax0)
    h = ts.heading
    ax1.axhline(0, color="#333", lw=0.6)
    if h:
        ax1.plot(h["t_used"], h["err_after"], ".", ms=1.5, color=P.COLORS["after"],
                 label=f"ψ − GPS course (RMS {fmt(h['rms_after'], 2)}°)")
        ax1.plot(h["t_used"], -h["err_before"], ".", ms=1.0, color=P.COLORS["before"], alpha=0.6,
                 label=f"ψ_mag − GPS course, no swing correction (RMS {fmt(h['rms_before'], 2)}°)")
    ax1.set_ylabel("heading − GPS course [deg]")
    ax1.set_xlabel(f"time since start of validation trial [{ts.unit}]")
    ax1.set_title("Validation trial: heading error on straight surface running")
    P.legend_outside(ax1)
    return P.figure_png(fig)


def model_coefficients(view: RunView) -> dict:
    """Model name → CoefficientSet of both models, from the run's steps (what exists)."""
    out = {}
    final, terms = view.final_coefficients, view.swing_terms
    if final is not None and terms is not None:
        out[AXIS_ALIGNED] = CoefficientSet(tuple(final[0]), tuple(final[1]), dict(terms), AXIS_ALIGNED, None,
                                             view.gps_delay_s)
    full = view.full_fit
    if full is not None and full.coefficients.soft_iron:
        out[FULL] = CoefficientSet.from_document(record_json(full.coefficients))  # the document's coefficient fields
    return out


def model_heading_errors(view: RunView, trial) -> dict:
    """Model name → (corrected heading [deg], heading − reference course [deg]) on ``trial``'s
    straight surface running; the course corrected for the full fit's current when the run's
    validation of the models was (so both models are drawn against the reference they were
    chosen on)."""
    full = view.full_fit
    if full is not None and full.validation_course_corrected_for_current and finite(full.fit.current_north_mps):
        trial = current_corrected_course(trial, float(full.fit.current_north_mps), float(full.fit.current_east_mps or 0.0))
    out = {}
    for name, c in model_coefficients(view).items():
        err, psi = heading_errors_deg(trial, c)
        out[name] = (np.mod(psi, 360.0), err)
    return out


_MODEL_COLOR = {AXIS_ALIGNED: "#e08214", FULL: "#2166ac"}


@P.style
def fig_model_comparison(view: RunView, trial) -> bytes:
    series = model_heading_errors(view, trial)
    fig, axes = P.new_figure(1, 1, height_in=4.2, right=P.LEGEND_MARGIN_IN)
    ax = axes[0, 0]
    ax.axhline(0, color="#333", lw=0.6)
    chosen = None if view.model_choice is None else view.model_choice.chosen
    for name, (psi, err) in series.items():
        if not err.size:
            continue
        i = P.stride_indices(err.size)
        rms = float(np.sqrt(np.mean(err ** 2)))
        ax.plot(psi[i], err[i], ".", ms=1.6, color=_MODEL_COLOR.get(name), alpha=0.7,
                label=f"{name}{' (chosen)' if name == chosen else ''}: RMS {rms:.2f}°")
    ax.set_xlim(0, 360)
    ax.set_xticks(range(0, 361, 45))
    ax.set_xlabel("corrected heading ψ [deg]")
    ax.set_ylabel("heading − reference course [deg]")
    ax.set_title(f"Both models on trial {trial.trial_id or ''}: heading error against heading")
    P.legend_outside(ax, markerscale=5)
    return P.figure_png(fig)


# ---------------------------------------------------------------------------------------------
# Building the figure set
# ---------------------------------------------------------------------------------------------

def _trial(trials, kind):
    trials = trials or {}
    t = trials.get(kind)
    if t is None and kind == "calibration":
        t = trials.get("spin")
    if t is not None and hasattr(t, "trial") and not hasattr(t, "mag"):
        t = t.trial  # a SimulatedTrial
    return t if t is not None and getattr(t, "n_samples", 0) > 1 else None


def _figure_set(view: RunView, trials) -> list[tuple[str, str, bytes | None, str]]:
    """(name, title, PNG or None, caption HTML) for every figure the data allow, in page order."""
    stages = {"sphere fit": view.sphere_coefficients, "final": view.final_coefficients}
    spin_t, oab_t, val_t = (_trial(trials, k) for k in CALIBRATION_KINDS)
    terms, delay = view.swing_terms, view.gps_delay_s
    spin = oab = val = None
    if spin_t is not None:
        spin = TrialSeries(spin_t, stages, terms=terms, gps_delay_s=delay, reference_nT=view.spin_reference)
        if view.spin_reference is None:
            spin.stages = {}
    if oab_t is not None:
        oab = TrialSeries(oab_t, stages, terms=terms, gps_delay_s=delay)
    if val_t is not None:
        val = TrialSeries(val_t, {"final": view.final_coefficients}, terms=terms, gps_delay_s=delay)
    out = []

    def add(name, title, caption, fn, *args, need=True):
        if not need:
            return
        try:
            png = fn(*args)
        except Exception as e:  # one figure failing must not cost the engineer the page
            png = P.message_figure(title, f"figure could not be drawn: {type(e).__name__}: {e}")
            caption = f"<b>Figure could not be drawn</b> ({esc(type(e).__name__)}: {esc(e)}). " + caption
        out.append((name, title, png, caption))

    has_final = view.final_coefficients is not None
    if spin is not None:
        add("spin_magnitude", "Spin test |H| before and after calibration",
            "Top: the raw magnitude in sensor units. Bottom: |H| with the sphere-fit and the final coefficients "
            "against the reference intensity H0 at the spin site (paper Figs. 7-9); shaded bands are the spin "
            "phases of the sub-window table. A flat line on H0 means the spin test is explained by the coefficients.",
            fig_spin_magnitude, view, spin)
        if not spin.stages:
            out[-1] = (out[-1][0], "Spin test raw |Ĥ| (no coefficients)", out[-1][2],
                       "The raw magnitude in sensor units; no calibrated |H| because the sphere fit was refused.")
        add("spin_attitude", "Spin test attitude and its coverage",
            "Roll and pitch of the spin test against the paper's ±55° / ±10° envelope. Too little roll and pitch "
            "leaves the vertical axis unobservable — the sphere fit then refuses (excitation in the sphere-fit "
            "table).", fig_spin_attitude, view, spin)
    if oab is not None and oab.stages:
        add("out_and_back_magnitude", "Out-and-back |H| before and after back-stepping",
            "|H| with the sphere-fit coefficients (orange) shows a step between the outbound and return legs when "
            "the vertical channel is mis-scaled; after back-stepping (blue) it should lie on H0 across the turn "
            "(paper Figs. 10-12). Shading marks the legs' steady parts used for the leg means.",
            fig_out_and_back_magnitude, view, oab)
    if view.passes:
        add("convergence", "Back-stepping convergence",
            "Left: the return-leg step after each pass (pass 0 = sphere fit), against the tolerance band. "
            "Middle: the leg-mean Hh, Hz and |H| errors against the reference. Right: sz and bz per pass "
            "(paper Tables 3-6).", fig_convergence, view)
    if (spin is not None and spin.stages) or (oab is not None and oab.stages):
        add("navigation_components", "Hh and Hz in the navigation frame against the reference",
            "The calibrated field levelled with the AHRS roll and pitch (eq. 23-24): horizontal Hh^n and vertical "
            "Hz^n against the IGRF reference, for the spin test and the out-and-back run. The y range is "
            "the reference ± 2500 nT.",
            fig_navigation_components, view, spin if spin is not None and spin.stages else None,
            oab if oab is not None and oab.stages else None)
    if oab is not None and has_final and terms is not None:
        add("heading_time", "Heading against GPS course over time (Fig. 13)",
            "Top: tilt-compensated magnetic heading before the swinging fit (orange), the corrected heading after it "
            "(blue) and GPS course over ground advanced by the GPS delay (green, surface only). Bottom: heading "
            "minus GPS course on the straight, steady surface running the swing fit uses.",
            fig_heading_time, view, oab)
        add("heading_error", "Heading error against heading with the fitted A..E curve",
            "Left: δψ = ψ_GPS − ψ_mag on straight surface running and the fitted curve "
            "A + B sin ψ + C cos ψ + D sin 2ψ + E cos 2ψ (eq. 19). Middle: what is left after the correction. "
            "Right (when a validation trial is given): the corrected heading's error on the validation trial.",
            fig_heading_error, view, oab, val if has_final else None)
    if spin is not None or oab is not None:
        add("field_clouds", "Raw and calibrated field point clouds",
            "The field samples in the three coordinate planes: raw (top, sensor units, with the fitted ellipsoid's "
            "central section) and calibrated (bottom, nT, with the sphere |H| = H0). The spin test (orange) covers "
            "only a band of the sphere — the limited excitation the back-stepping compensates.",
            fig_field_clouds, view, spin, oab)
    full = view.full_fit
    model_trial = None if full is None else (val_t if full.validation_is_separate else oab_t)
    if model_trial is not None:
        add("model_comparison", "Both models: heading error against heading",
            "The heading error of the paper's axis-aligned model (orange) and the full model (blue) on "
            + ("the validation trial" if full.validation_is_separate else "the out-and-back run")
            + "'s straight surface running, against GPS course"
            + (" corrected for the water current the full fit estimated (the reference the models were chosen on)"
               if full.validation_course_corrected_for_current else "")
            + ". A heading-dependent pattern left in one model is what it cannot describe.",
            fig_model_comparison, view, model_trial)
    add_current_figure(add, view, trials)  # issue 16: only when the run compensated a current
    if val is not None and has_final:
        add("validation", "Validation trial: |H| and heading against the references",
            "The final coefficients applied to the separate validation trial: |H| against H0 and the corrected "
            "heading against GPS course on straight surface running.", fig_validation, view, val)
    return out


def run_figures(run: dict | RunRecord, trials: dict) -> dict[str, bytes]:
    """Every figure of the run report as PNG bytes, by name (see :data:`FIGURE_NAMES`).

    run : the calibration-run record (as :func:`run_report_html`); trials : kind → TrialData.
    A figure whose data are absent (a refused step, a trial not given) is left out.
    """
    return {name: png for name, _, png, _ in _figure_set(RunView(run), trials)}


# ---------------------------------------------------------------------------------------------
# Tables and the page
# ---------------------------------------------------------------------------------------------

def _verdict(view: RunView) -> str:
    errors = view.errors
    gates = view.headline_gates  # the published model's, not the paper's by default
    failed = [g for g in gates if not g.passed]
    of = f" of the {esc(view.published_model)} model" if view.model_choice else ""
    if view.unreadable:
        # Not the data's content: a stored file is damaged. Name it first, then the run's own error.
        items = "".join(f"<li><b>{esc(kind)} trial</b>: {esc(why)}</li>" for kind, why in view.unreadable.items())
        items += "".join(f"<li>{esc(e)}</li>" for e in errors)
        n = len(view.unreadable)
        return (f'<div class="verdict bad" id="refusal"><h2>Damaged trial file{"s" if n > 1 else ""} — status '
                f"{esc(view.status)}</h2><p>{'These stored trial files cannot' if n > 1 else 'A stored trial file cannot'} "
                "be read, so the run could not use "
                f"{'them' if n > 1 else 'it'}. Restore the file from a backup (or ingest the original log again), "
                f"then calibrate again:</p><ul>{items}</ul></div>")
    if errors and view.status == "failed":
        items = "".join(f"<li>{esc(e)}</li>" for e in errors)
        return (f'<div class="verdict bad" id="refusal"><h2>Calibration failed — status {esc(view.status)}</h2>'
                "<p>The run stopped on an error, not on the data's quality; nothing was stored from it. "
                f"The error:</p><ul>{items}</ul></div>")
    if errors:
        items = "".join(f"<li>{esc(e)}</li>" for e in errors)
        return (f'<div class="verdict bad" id="refusal"><h2>Calibration refused — status {esc(view.status)}</h2>'
                f"<p>A step could not be computed from the data, so no coefficients were produced from it. "
                f"What the data lack and what to do:</p><ul>{items}</ul></div>")
    if failed:
        items = "".join(f"<li><b>{esc(g.name)}</b>: {esc(g.message)} {_code(g)}</li>" for g in failed)
        return (f'<div class="verdict bad" id="refusal"><h2>Rejected: {len(failed)} of {len(gates)} gates{of} failed '
                f"— status {esc(view.status)}</h2><p>This calibration is stored with its reasons and is not "
                f"served to the vehicle.</p><ul>{items}</ul></div>")
    if gates:
        version = view.record.version or _d(view.document).get("version")
        v = f" — version {esc(version)}" if version is not None else ""
        model = f" Published model: {esc(view.published_model)}." if view.model_choice else ""
        return (f'<div class="verdict ok"><h2>Accepted: all {len(gates)} gates{of} passed{v}</h2>'
                f"<p>Status {esc(view.status)}.{model} Check the figures: |H| flat across the out-and-back turn and the "
                f"heading on the GPS course.</p></div>")
    return (f'<div class="verdict warn"><h2>Incomplete run — status {esc(view.status)}</h2>'
            "<p>No gate results were recorded; the report shows the steps that exist.</p></div>")


def _cards(view: RunView) -> str:
    gates = {g.name: g for g in view.headline_gates}
    sphere, backstep, val = view.sphere, view.backstep, view.validation
    res = None if backstep is None else backstep.result
    head = view.headline
    pub, other = (head.published, head.other) if head is not None else (None, None)
    swing = None if view.swing is None else view.swing.residual_rms_deg
    if view.published_model == FULL and "swing_residual" in gates and finite(gates["swing_residual"].value):
        swing = gates["swing_residual"].value  # the swing fit on the full model
    if pub is not None:
        heading_rms, total_rms = pub.heading_rms_deg, pub.total_rms_nT
    else:
        heading_rms = None if val is None else val.heading_rms_deg
        total_rms = None if val is None else val.total_rms_error_nT
    # The paper's steps (sphere fit, back-stepping) belong to the axis-aligned model; the
    # validation figures are the published model's, with the other model's beside them.
    items = [
        ("sphere fit |H| residual", None if sphere is None else sphere.fit.residual_rms_nT, "nT", 1, "sphere_residual",
         None),
        ("back-stepping passes", None if res is None else res.n_passes, "", 0, None, None),
        ("final return-leg step", None if res is None else res.final_step_nT, "nT", 1, "backstep_converged", None),
        ("swing residual", swing, "°", 2, "swing_residual", None),
        ("validation heading RMS", heading_rms, "°", 2, "validation_heading_rms",
         other and (other.model, other.heading_rms_deg)),
        ("validation |H| RMS", total_rms, "nT", 1, "validation_total_rms", other and (other.model, other.total_rms_nT)),
    ]
    out = ['<div class="cards">']
    if other is not None:
        out.append(f'<div class="card ok" data-headline-model="{esc(pub.model)}"><div class="k">published model</div>'
                   f'<div class="v">{esc(pub.model)}</div><div class="k">other: {esc(other.model)}</div></div>')
    for k, v, unit, digits, gate, beside in items:
        if v is None and gate not in gates:
            continue
        kind = ""
        if gate in gates:
            kind = "ok" if gates[gate].passed else "bad"
        label = f"{k} — {pub.model}" if beside and pub else k
        extra = (f'<div class="k other">{esc(beside[0])}: {esc(fmt(beside[1], digits, unit))}</div>'
                 if beside else "")
        out.append(f'<div class="card {kind}"><div class="k">{esc(label)}</div><div class="v">{esc(fmt(v, digits, unit))}'
                   f"</div>{extra}</div>")
    out.append("</div>")
    return "".join(out)


def _header(view: RunView, trials) -> str:
    r = view.record
    doc = _d(view.document)
    version = r.version if r.version is not None else doc.get("version")
    pairs = [("run", view.run_id), ("vehicle", view.vehicle_id), ("status", view.status),
             ("created", fmt_time(r.created_at)), ("finished", fmt_time(r.finished_at)),
             ("coefficient version", "—" if version is None else f"{version} ({doc.get('status', '') or '—'})"),
             ("level", _level_text(view.level))]
    trial_ids = view.trial_ids
    for kind in CALIBRATION_KINDS:
        t = _trial(trials, kind)
        tid = trial_ids.get(kind) or (t.trial_id if t is not None else None)
        if tid or t is not None:
            extra = f" — {t.n_samples:,} samples, {t.duration_s / 60:.1f} min" if t is not None else " — not loaded"
            if t is None and kind in view.unreadable:
                extra = " — its data file is damaged (see above)"
            pairs.append((f"{kind} trial", f"{tid or '(unnamed)'}{extra}"))
    return kv_table(pairs)


def _level_text(level: str) -> str:
    """What a calibration level went through (issue 17: calibration.levels), for the run's header."""
    if level not in LEVELS:
        return level
    return f"{level} — {level_of(level).went_through}"


def _sphere_section(view: RunView, trials) -> str:
    out = []
    sphere = view.sphere
    spin_t = _trial(trials, "calibration")
    rows = []
    if sphere is not None:
        fit, ref = sphere.fit, sphere.reference
        excitation = (fit.excitation.x, fit.excitation.y, fit.excitation.z)
        for i, ax in enumerate(AXES):
            e = excitation[i]
            ok = finite(e) and e >= view.min_excitation
            rows.append([esc(ax), esc(fmt(_at(fit.bias, i), 1)), esc(fmt_sig(_at(fit.scale, i), 5)),
                         esc(fmt(e, 3)) + ("" if ok else " " + badge("below minimum", "bad"))])
        out.append(table(["axis", "bias b [sensor units]", "scale s [sensor units/nT]",
                          f"excitation [-] (min {view.min_excitation:g})"], rows, numeric=(1, 2, 3)))
        out.append(kv_table([
            ("|H| residual after the fit", fmt(fit.residual_rms_nT, 1, "nT")),
            ("condition number (column-scaled regressor)", fmt(fit.condition_number, 1)),
            ("samples", fmt(fit.n_samples, 0)),
            ("reference at the spin site (IGRF)",
             f"H0 {fmt(ref.total_nT, 0)} nT, Hh {fmt(ref.horizontal_nT, 0)} nT, "
             f"Hz {fmt(ref.down_nT, 0)} nT, declination {fmt(ref.declination_deg, 2)}°, "
             f"at {fmt(ref.lat_deg, 4)}° N {fmt(ref.lon_deg, 4)}° E on {ref.date}"),
        ]))
    if spin_t is not None:
        r0, r1 = attitude_span_deg(spin_t.roll_deg)
        p0, p1 = attitude_span_deg(spin_t.pitch_deg)
        out.append('<p class="note">Spin test attitude (2nd-98th percentile): roll '
                   f"{esc(fmt(r0))}° … {esc(fmt(r1))}°, pitch {esc(fmt(p0))}° … {esc(fmt(p1))}° "
                   f"(the paper's spin: roll ±{PAPER_ROLL_DEG:g}°, pitch ±{PAPER_PITCH_DEG:g}°).</p>")
    if sphere is None:
        out.append('<p class="note">No sphere fit was recorded for this run.</p>')
    return "".join(out)


#: Table 2's rows that are the paper's (coefficients and levelled-field means); the rest are
#: this implementation's diagnostics, shown below them under their own heading.
TABLE2_PAPER_ROWS = 9


def _table2_cell(name: str, v) -> str:
    if "[sensor units/nT]" in name:
        return esc(fmt_sig(v, 5))
    if name.startswith("excitation"):
        return esc(fmt(v, 3))
    if name == "samples":
        return esc(fmt(v, 0))
    return esc(fmt(v, 1))


def _table2_section(view: RunView) -> str:
    """The paper's Table 2: a column per spin-test phase ("state 1 … 4" over its rotations), the
    paper's nine rows first, then the diagnostics. Labels and numbers never wrap, and a refused
    window's message is a numbered note under the table, so no cell grows wide (issue 27)."""
    sphere = view.sphere
    if sphere is None or not sphere.windows:
        return '<p class="note">No sub-window fits were recorded.</p>'
    windows = sphere.windows
    labels, rows = table2_rows(windows, sphere.reference)
    scores = [w.score_nT if finite(w.score_nT) else np.inf for w in windows]
    best = int(np.argmin(scores)) if scores and np.isfinite(min(scores)) else None
    heads = ["quantity"] + [f"state {k + 1}" + (" ★" if k == best else "") + "<br>"
                            + esc(lab.replace("_", " + ")) + (" (used)" if lab == "whole" else "")
                            for k, lab in enumerate(labels)] + ["reference<br>(IGRF)"]
    refusals = {row[0]: row for row in rows}["refusal"][1:-1]
    notes = [(k, str(v)) for k, v in enumerate(refusals) if v]
    html_rows, classes = [], []
    for r, row in enumerate(rows):
        name, vals, ref = row[0], row[1:-1], row[-1]
        if name == "refusal":
            if not notes:
                continue
            cells = ["refusal"] + [f'<span class="muted">refused ({k + 1})</span>' if v else "" for k, v in
                                   enumerate(vals)] + [""]
        else:
            cells = [esc(name)] + [_table2_cell(name, v) for v in vals + [ref]]
        if r == TABLE2_PAPER_ROWS:
            html_rows.append(["diagnostics of each fit (not in the paper)"] + [""] * (len(heads) - 1))
            classes.append("group")
        html_rows.append(cells)
        classes.append("")
    note_items = "".join(f"<li>({k + 1}) state {k + 1}, {esc(labels[k].replace('_', ' + '))}: {esc(msg)}</li>"
                         for k, msg in notes)
    return (table(heads, html_rows, numeric=tuple(range(1, len(heads))), row_classes=classes, cls="t2")
            + (f'<ol class="note" style="list-style: none">{note_items}</ol>' if notes else "")
            + '<p class="note">Each column is a sphere fit on one phase of the spin test (paper Table 2); its '
            "coefficients are applied to the whole spin test and the levelled-field means compared with the "
            "reference. ★ marks the best score; the calibration uses the whole test.</p>")


def _backstep_section(view: RunView) -> str:
    if view.backstep is None:
        return '<p class="note">The back-stepping did not run for this run.</p>'
    res, legs, ref = view.backstep.result, view.backstep.legs, view.backstep.reference
    rows = []
    for p in view.passes:
        o, r = p.outbound, p.return_
        scale = p.scale or (None,) * 3
        rows.append([esc(p.index), *[esc(fmt_sig(v, 5)) for v in scale], esc(fmt(_at(p.bias, 2), 1)),
                     esc(fmt(o.horizontal_nT, 0)), esc(fmt(o.vertical_nT, 0)), esc(fmt(o.total_nT, 0)),
                     esc(fmt(r.horizontal_nT, 0)), esc(fmt(r.vertical_nT, 0)), esc(fmt(r.total_nT, 0)),
                     esc(fmt(p.step_nT, 1)), esc("; ".join(p.notes))])
    verdict = (badge("converged", "ok") if res.converged else badge("not converged", "bad")) + " " + (
        badge("plausible", "ok") if res.plausible else badge("implausible", "bad"))
    reasons = "".join(f"<li>{esc(x.message)} {_code(x)}</li>" for x in res.reasons)
    return (f"<p>{verdict} after {esc(res.n_passes)} pass(es); final step "
            f"{esc(fmt(res.final_step_nT, 1, 'nT'))} (tolerance {esc(fmt(res.tolerance_nT, 0, 'nT'))}).</p>"
            + (f"<ul>{reasons}</ul>" if reasons else "")
            + table(["pass", "sx", "sy", "sz", "bz", "out Hh", "out Hz", "out |H|", "ret Hh", "ret Hz", "ret |H|",
                     "step [nT]", "corrections"], rows, numeric=tuple(range(0, 12)))
            + '<p class="note">Leg means over the legs\' steady parts [nT]; the step is (return |H| − H0) − '
            "(outbound |H| − H0). "
            f"Legs: outbound {esc(fmt(legs.outbound_heading_deg, 1))}° ({esc(fmt(legs.outbound_samples, 0))} "
            f"samples), return {esc(fmt(legs.return_heading_deg, 1))}° ({esc(fmt(legs.return_samples, 0))} "
            f"samples). Reference at the run's mid-point: H0 {esc(fmt(ref.total_nT, 0))} nT, Hh "
            f"{esc(fmt(ref.horizontal_nT, 0))} nT, Hz {esc(fmt(ref.down_nT, 0))} nT.</p>")


def _swing_section(view: RunView) -> str:
    sw = view.swing
    if sw is None:
        return '<p class="note">The swinging fit did not run for this run.</p>'
    terms = view.swing_terms or {}
    fitted = set(sw.fitted_terms or SWING_TERMS)
    rows = [[esc(k), esc(fmt(terms.get(k), 5)), esc(fmt(math.degrees(terms.get(k) or 0.0), 3)),
             badge("fitted", "ok") if k in fitted else badge("not determined", "warn")] for k in SWING_TERMS]
    a_alone = sw.a_alone_rad
    return (table(["term", "value [rad]", "value [deg]", ""], rows, numeric=(1, 2)) + kv_table([
        ("residual after the fit", fmt(sw.residual_rms_deg, 2, "deg")),
        ("A fitted alone (cross-check)", f"{fmt(a_alone, 5)} rad ({fmt(math.degrees(a_alone), 2) if finite(a_alone) else '—'}°)"),
        ("samples (straight surface running)", fmt(sw.n_samples, 0)),
        ("30° heading sectors with reference data", fmt(sw.heading_sectors, 0)),
        ("GPS delay", f"{fmt(sw.gps_delay_s, 2)} s" + (" (estimated)" if sw.delay_estimated else "")),
        ("condition number", fmt(sw.condition_number, 2)),
        ("undetermined terms", ", ".join(sw.undetermined_terms) or "none"),
    ]))


@dataclass(frozen=True)
class FullCoefficients:
    """The full model's coefficients as a vehicle applies them: H = W (raw − b) [nT]."""

    bias: list          # b: the under-way hard-iron bias [sensor units]
    soft_iron: list     # W: 3 rows of 3 [nT per sensor unit]
    swing_rad: dict     # A..E after the full model [rad]
    gps_delay_s: float | None


def full_coefficients(view: RunView) -> FullCoefficients | None:
    """The full model's coefficients: the document's when it is the full model (what the vehicle
    is sent), else the run's ``full_fit`` step's; None when there is no full model."""
    doc = _d(view.document)
    if doc.get("model") == FULL and _vec(doc.get("bias")) and doc.get("soft_iron"):
        return FullCoefficients(_vec(doc["bias"]), doc["soft_iron"], _d(doc.get("swing_rad")), doc.get("gps_delay_s"))
    full = view.full_fit
    if full is None or not (_vec(full.fit.bias_underway) and full.fit.W):
        return None
    return FullCoefficients(_vec(full.fit.bias_underway), full.fit.W, swing_terms_rad(full.coefficients.swing_rad),
                            full.fit.gps_delay_s)


def _model_label(view: RunView, name: str) -> str:
    """``full model — published`` (or ``— chosen, not published (rejected)``, ``— not published``)."""
    shown = {FULL: "Full model: H = W (raw − b)", AXIS_ALIGNED: "Axis-aligned model (paper): H = (raw − b) / s"}[name]
    chosen = (view.published_model or AXIS_ALIGNED) == name
    status = _d(view.document).get("status") or view.status
    if not chosen:
        return f"{shown} — not published"
    if status == "published":
        return f"{shown} — published"
    return f"{shown} — chosen, not published ({status})"


def _full_coefficients_html(view: RunView, full: FullCoefficients) -> str:
    rows = [[esc(ax), esc(fmt(full.bias[i], 1)), *[esc(fmt_sig(v, 6)) for v in (full.soft_iron[i] or [])]]
            for i, ax in enumerate(AXES)]
    return (f'<div data-model="{esc(FULL)}"><h3>{esc(_model_label(view, FULL))}</h3>'
            + table(["axis", "b under way<br>[sensor units]", "W x<br>[nT/sensor unit]", "W y<br>[nT/sensor unit]",
                           "W z<br>[nT/sensor unit]"], rows,
                    numeric=(1, 2, 3, 4)) + "</div>")


def _paper_coefficients_html(view: RunView) -> str:
    final, sphere = view.final_coefficients, view.sphere_coefficients
    rows = []
    for i, ax in enumerate(AXES):
        row = [esc(ax)]
        for c in (sphere, final):
            row += [esc(fmt(c[0][i], 1)), esc(fmt_sig(c[1][i], 5))] if c else ["—", "—"]
        rows.append(row)
    return (f'<div data-model="{esc(AXIS_ALIGNED)}"><h3>{esc(_model_label(view, AXIS_ALIGNED))}</h3>'
            + table(["axis", "sphere fit b<br>[sensor units]", "sphere fit s<br>[sensor units/nT]", "final b<br>[sensor units]",
                     "final s<br>[sensor units/nT]"], rows, numeric=(1, 2, 3, 4)) + "</div>")


def _coefficient_section(view: RunView) -> str:
    """The published model's coefficients first, the other model's beside them, each labelled;
    then both models' swing terms and GPS delay (issue 27: the full model, when published, is
    what this section shows first)."""
    full = full_coefficients(view)
    paper = view.final_coefficients is not None or view.sphere_coefficients is not None
    if full is None and not paper:
        return '<p class="note">No coefficients were produced.</p>'
    blocks = {FULL: _full_coefficients_html(view, full) if full else "",
              AXIS_ALIGNED: _paper_coefficients_html(view) if paper else ""}
    first = FULL if (view.published_model == FULL and full) else AXIS_ALIGNED
    order = [first] + [n for n in (AXIS_ALIGNED, FULL) if n != first]
    models = [n for n in order if blocks[n]]
    swing = {FULL: full.swing_rad if full else None, AXIS_ALIGNED: view.swing_terms}
    delay = {FULL: full.gps_delay_s if full else None, AXIS_ALIGNED: view.gps_delay_s if paper else None}
    heads = ["term"] + [esc(n) + (" (published)" if "— published" in _model_label(view, n) else "") for n in models]
    rows = [[esc(f"swing {k} [rad]")] + [esc(fmt(_d(swing[n]).get(k), 5)) if swing[n] else "—" for n in models]
            for k in SWING_TERMS]
    rows.append(["GPS delay [s]"] + [esc(fmt(delay[n], 2)) for n in models])
    extra = []
    doc_ref = _d(_d(view.document).get("reference_field"))
    if doc_ref:
        extra.append(("reference field in the document", f"{doc_ref.get('model', '')} H0 {fmt(doc_ref.get('total_nT'), 0)} nT, "
                      f"declination {fmt(doc_ref.get('declination_deg'), 2)}°"))
    return (f'<div class="side">{"".join(blocks[n] for n in models)}</div>'
            + table(heads, rows, numeric=tuple(range(1, len(heads)))) + (kv_table(extra) if extra else "")
            + '<p class="note">A vehicle applies its model: H = (raw − b) / s per axis (axis-aligned) or '
            "H = W (raw − b) (full), the tilt-compensated heading ψ_mag, then ψ = ψ_mag + A + B sin ψ_mag + "
            "C cos ψ_mag + D sin 2ψ_mag + E cos 2ψ_mag.</p>")


def _model_validation(view: RunView, name: str) -> ValidationFigures:
    """A model's validation figures as the choice compared them, else its own step's (none
    recorded: all None)."""
    choice = view.model_choice
    compared = None if choice is None else (choice.axis_aligned if name == AXIS_ALIGNED else choice.full)
    if compared is not None and (compared.heading_rms_deg is not None or compared.total_rms_error_nT is not None):
        return ValidationFigures(compared.heading_rms_deg, compared.heading_max_deg, compared.total_rms_error_nT)
    if name == AXIS_ALIGNED:
        own = view.validation
    else:
        own = None if view.full_fit is None else view.full_fit.validation
    if own is None:
        return ValidationFigures()
    return ValidationFigures(own.heading_rms_deg, own.heading_max_deg, own.total_rms_error_nT)


def _models_section(view: RunView) -> str:
    """Both models side by side (runs with a ``full_fit`` step)."""
    full, refusal, choice = view.full_fit, view.full_fit_refusal, view.model_choice
    fit = None if full is None else full.fit
    chosen = None if choice is None else choice.chosen
    out = []
    if choice is not None:
        out.append(f"<p>Published model: {badge(chosen, 'ok')} — {esc(choice.reason)}</p>")
    if refusal is not None and refusal.error:
        out.append(f'<p class="note">The full fit was refused: {esc(refusal.error)}. The paper\'s model is used '
                   "alone.</p>")
    gates = {AXIS_ALIGNED: view.paper_gates, FULL: () if full is None else full.gates}
    # The calibration's own uncertainty, and with the per-sample noise (AHRS, magnetometer) added:
    # the second is what one heading sample should scatter by.
    sigma = {} if fit is None else {s.sector_start_deg: s.sigma_deg for s in fit.heading_sigma_by_sector_deg}
    totals = {} if fit is None else {s.sector_start_deg: s.sigma_deg for s in fit.heading_total_sigma_by_sector_deg}
    names = [n for n in MODEL_NAMES if n == AXIS_ALIGNED or fit is not None]
    heads = ["", *[esc(n) + (" ★ chosen" if n == chosen else "") for n in names]]
    rows = []

    def row(label, values):
        rows.append([esc(label), *values])

    vals = {n: _model_validation(view, n) for n in names}
    row("validation heading RMS [deg]", [esc(fmt(vals[n].heading_rms_deg, 2)) for n in names])
    row("validation heading max [deg]", [esc(fmt(vals[n].heading_max_deg, 2)) for n in names])
    row("validation |H| RMS [nT]", [esc(fmt(vals[n].total_rms_error_nT, 1)) for n in names])
    for s0 in sorted(sigma):
        row(f"predicted heading σ {fmt(s0, 0)}°–{fmt((s0 or 0) + 45, 0)}°: calibration / per sample [deg]",
            ["—" if n == AXIS_ALIGNED else esc(f"{fmt(sigma[s0], 3)} / {fmt(totals.get(s0), 2)}") for n in names])
    row("gates", [(badge("pass", "ok") if gates[n] and all(g.passed for g in gates[n]) else badge("FAIL", "bad"))
                  + " " + esc(", ".join(g.name for g in gates[n] if not g.passed)) for n in names])
    out.append(table(heads, rows, numeric=tuple(range(1, len(heads)))))
    if choice is not None:
        out.append('<p class="note">Both models validated on the same reference'
                   + (": GPS course corrected for the current the full fit estimated"
                      if full is not None and full.validation_course_corrected_for_current else "")
                   + ". The rule: a model whose gates pass beats one whose gates fail, then the lower heading RMS, "
                   "then the lower |H| RMS, ties to the axis-aligned model.</p>")
    if fit is not None:
        out.append("<h3>Full model coefficients: H = W (raw − b)</h3>")
        out.append(table(["W [nT / sensor unit]", "x", "y", "z"],
                         [[esc(a), *[esc(fmt_sig(v, 6)) for v in r]] for a, r in zip(AXES, fit.W)],
                         numeric=(1, 2, 3)))
        br, bu = _vec(fit.bias_at_rest) or [None] * 3, _vec(fit.bias_underway) or [None] * 3
        out.append(table(["axis", "bias at rest (spin test) [sensor units]", "bias under way (published) [sensor units]"],
                         [[esc(a), esc(fmt(br[i], 1)), esc(fmt(bu[i], 1))] for i, a in enumerate(AXES)],
                         numeric=(1, 2)))
        cn, ce = fit.current_north_mps, fit.current_east_mps
        speed = math.hypot(cn, ce) if finite(cn) and finite(ce) else None
        toward = math.degrees(math.atan2(ce, cn)) % 360 if speed else None
        terms = swing_terms_rad(full.coefficients.swing_rad)
        out.append(kv_table([
            ("GPS delay", f"{fmt(fit.gps_delay_s, 2)} ± {fmt(fit.parameter_sd.get('gps_delay_s'), 2)} s"),
            ("water current", f"{fmt(speed, 3)} m/s towards {fmt(toward, 0)}° (north {fmt(cn, 3)}, east {fmt(ce, 3)} m/s)"),
            ("spin site field |H| / down", f"{fmt(fit.site_total_nT, 0)} / {fmt(fit.site_vertical_nT, 0)} nT"),
            ("swing A..E after the full model [rad]", ", ".join(f"{k} = {fmt(v, 5)}" for k, v in terms.items())),
            ("least squares", f"{'converged' if fit.converged else 'NOT converged'}, {fmt(fit.nfev, 0)} evaluations"),
        ]))
        if fit.blocks:
            out.append(table(["block", "samples", "sigma", "RMS", "outliers", "unit"],
                             [[esc(b.name), esc(fmt(b.n_samples, 0)), esc(fmt(b.sigma, 3)), esc(fmt(b.rms, 3)),
                               esc(fmt(100 * (b.outlier_fraction or 0.0), 1)) + " %", esc(b.unit)] for b in fit.blocks],
                             numeric=(1, 2, 3, 4)))
        if gates[FULL]:
            out.append("<h3>Full model gates</h3>" + table(
                ["gate", "result", "value", "threshold", "reason"],
                [[esc(g.name), badge("pass", "ok") if g.passed else badge("FAIL", "bad"),
                  esc(fmt(g.value, 3)), esc(fmt(g.limit, 3)), esc(g.message) + " " + _code(g)]
                 for g in gates[FULL]], numeric=(2, 3)))
    return "".join(out)


def _code(reason: Reason | GateResult) -> str:
    """A reason's (or gate's) stable code, shown beside its message."""
    return f'<code class="reason-code">{esc(reason.code)}</code>'


def _gates_section(view: RunView) -> str:
    gates = view.gates
    if not gates:
        return '<p class="note">No gates were evaluated' + (" — the run was refused before them." if view.errors else ".") + "</p>"
    rows, classes = [], []
    for g in gates:
        ok = bool(g.passed)
        rows.append([esc(g.name), badge("pass", "ok") if ok else badge("FAIL", "bad"),
                     esc(fmt(g.value, 3)), esc(fmt(g.limit, 3)), esc(g.message) + " " + _code(g)])
        classes.append("" if ok else "fail")
    return table(["gate", "result", "value", "threshold", "reason"], rows, numeric=(2, 3), row_classes=classes)


def _validation_section(view: RunView) -> str:
    v = view.validation
    if v is None:
        return '<p class="note">No validation was recorded.</p>'
    pairs = [("trial", v.trial_id or "(the calibration run itself)"), ("samples", fmt(v.n_samples, 0)),
             ("|H| − H0 mean / RMS", f"{fmt(v.total_mean_error_nT, 1)} / {fmt(v.total_rms_error_nT, 1)} nT"),
             ("Hh − Hh_ref mean", fmt(v.horizontal_mean_error_nT, 1, "nT")),
             ("Hz − Hz_ref mean", fmt(v.vertical_mean_error_nT, 1, "nT")),
             ("out-and-back step", fmt(v.step_nT, 1, "nT")),
             ("heading − GPS course RMS / max / mean",
              f"{fmt(v.heading_rms_deg, 2)} / {fmt(v.heading_max_deg, 2)} / {fmt(v.heading_mean_deg, 2)} deg"),
             ("heading samples", fmt(v.n_heading_samples, 0))]
    out = kv_table(pairs)
    if v.heading_by_sector:
        width = 45.0
        rows = [[esc(f"{fmt(s.sector_start_deg, 0)}°–{fmt((s.sector_start_deg or 0) + width, 0)}°"),
                 esc(fmt(s.rms_deg, 2)), esc(fmt(s.max_deg, 2)), esc(fmt(s.n_samples, 0))]
                for s in v.heading_by_sector]
        out += "<h3>Heading error by sector</h3>" + table(["heading sector", "RMS [deg]", "max [deg]", "samples"], rows,
                                                          numeric=(1, 2, 3))
    return out


def _without_nulls(value):
    """A JSON value with every null member of its objects left out (at any depth)."""
    if isinstance(value, dict):
        return {k: _without_nulls(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_without_nulls(v) for v in value]
    return value


def _recorded_json(value) -> dict:
    """What a run recorded of its parameters or metrics, as JSON: the record's fields that hold a
    value (a field the run left unset is null in the typed record, and left out here)."""
    return {} if value is None else _without_nulls(record_json(value))


def _json_block(d) -> str:
    try:
        text = json.dumps(d, indent=1, sort_keys=True, default=str)
    except (TypeError, ValueError):
        text = str(d)
    return f'<pre class="mono">{esc(text)}</pre>'


def run_report_html(run: dict | RunRecord, trials: dict, *, document: dict | None = None,
                    unreadable: dict | None = None) -> str:
    """The run report as one self-contained HTML page.

    Parameters
    ----------
    run : dict or RunRecord — the calibration-run record as the store returns it: ``run_id``,
        ``vehicle_id``, ``status``, ``created_at``, ``parameters``, ``inputs``, ``steps``
        (a list of ``{"step", "inputs", "outputs"}``), ``metrics``, ``gates``, ``version``,
        ``error`` — read as :class:`calibration.record.RunRecord` (an earlier schema version
        through its upgrade), or that record itself; a rejected run may lack later steps;
        ``error`` is shown as the refusal. A record that does not fit its schema gives a page
        saying why.
    trials : dict — trial kind ("calibration", "out_and_back", "validation") → TrialData,
        for the time-series figures; a kind left out leaves its figures out.
    document : dict, optional — the docs/coefficient-document.md coefficient document of the version this run made.
    unreadable : dict, optional — trial kind → why that trial's stored file cannot be read; the
        verdict names each damaged file.
    """
    try:
        view = RunView(run, document, dict(unreadable or {}))
    except RecordError as e:  # a record this code cannot read: say so, never a half-read report
        rid = str((run or {}).get("run_id") or "(no run id)")
        return page(f"Calibration run {rid}", f"<h1>Calibration run {esc(rid)}</h1>"
                    f'<p class="note">This run record cannot be read: {esc(str(e))}</p>')
    figs = _figure_set(view, trials)
    fig = figure_renderer(figs)

    sections = [
        ("verdict", None, _verdict(view) + _cards(view)),
        ("run", "Run", _header(view, trials)),
        ("magnitude", "Field magnitude |H| — spin test and out-and-back run",
         fig("spin_magnitude") + fig("out_and_back_magnitude") + fig("convergence")
         + "<h3>Back-stepping passes (paper Tables 3-6)</h3>" + _backstep_section(view)),
        ("navigation", "Hh and Hz in the navigation frame", fig("navigation_components") or
         '<p class="note">Not available: no coefficients were produced, or no spin or out-and-back trial was '
         "given.</p>"),
        ("heading", "Heading against GPS course", fig("heading_time") + fig("heading_error")
         + "<h3>Swinging fit (paper Table 7)</h3>" + _swing_section(view)),
        ("clouds", "Field point clouds and spin-test coverage", fig("field_clouds") + fig("spin_attitude")
         + "<h3>Sphere fit (step 1)</h3>" + _sphere_section(view, trials)),
        ("table2", "Spin-test sub-windows (paper Table 2)", _table2_section(view)),
        ("coefficients", "Coefficients", _coefficient_section(view)),
        ("gates", "Quality gates", _gates_section(view)),
        ("validation", "Validation", fig("validation") + _validation_section(view)),
    ]
    if view.compares_models:
        sections.insert(2, ("models", "Models side by side: axis-aligned (paper) and full",
                            _models_section(view) + fig("model_comparison")))
    current = current_section(view, fig)
    if current is not None:
        sections.insert(3 if view.compares_models else 2,
                        ("currents", "Thruster-current compensation", current))
    comparison = comparison_of(view.document)
    if comparison is not None:  # issue 17: did it replace the version in service?
        sections.insert(1, ("champion", "Champion and challenger", comparison_html(comparison)))
    params = _recorded_json(view.record.parameters)
    metrics = _recorded_json(view.record.metrics)
    if params or metrics:
        sections.append(("parameters", "Run parameters and metrics",
                         ("<h3>Parameters</h3>" + _json_block(params) if params else "")
                         + ("<h3>Metrics</h3>" + _json_block({k: v for k, v in metrics.items() if k != "gates"})
                            if metrics else "")))
    toc = " ".join(f'<a href="#{esc(k)}">{esc(t)}</a>' for k, t, _ in sections if t)
    body = [f"<h1>Calibration run {esc(view.run_id)} — vehicle {esc(view.vehicle_id)} "
            f"{badge(view.status, status_kind(view.status))}</h1>",
            f'<p class="sub">Magnetometer calibration by sphere fit, back-stepping and swinging fit '
            f"(Nourmohammadi &amp; Sabet 2022). Created {esc(fmt_time(view.record.created_at))}.</p>",
            f'<nav class="toc">{toc}</nav>']
    for key, title, content in sections:
        body.append(f'<section id="{esc(key)}">' + (f"<h2>{esc(title)}</h2>" if title else "") + content + "</section>")
    body.append('<p class="note">Plotted series are decimated for drawing: magnitudes and components by a min/max '
                f"envelope (at most {P.MAX_LINE_POINTS} points per line, extremes kept), headings and point clouds "
                f"by an even stride (at most {P.MAX_SCATTER_POINTS} points). All statistics use every sample.</p>")
    return page(f"Calibration run {view.run_id} — {view.vehicle_id}", "".join(body))


def run_record_from_result(result, trials: dict | None = None, *, vehicle_id: str, run_id: str = "local") -> dict:
    """A run record, shaped as the store returns it, from a :class:`CalibrationResult` (or a
    :class:`calibration.method.BothResult`, whose ``full_fit`` and ``choose_model`` come along):
    :func:`calibration.method.run_record`, the producer the flow records through, as JSON.
    ``trials`` is accepted for the callers' convenience; the record names the trials the result
    was computed from."""
    return record_json(run_record(result, vehicle_id=vehicle_id, run_id=run_id, created_at=utc_now().isoformat()))


def run_report_from_result(result, trials: dict, *, vehicle_id: str, run_id: str = "local") -> str:
    """The run report of a :class:`CalibrationResult` computed in this process (tests, demo)."""
    run = run_record_from_result(result, trials, vehicle_id=vehicle_id, run_id=run_id)
    document = result.document(vehicle_id=vehicle_id,
                               trials={k: v for k, v in run["inputs"]["trials"].items() if v is not None})
    document["status"] = "not stored"
    return run_report_html(run, trials, document=document)
