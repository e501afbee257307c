"""The vehicle history report: every coefficient and quality figure across versions, and the
drift checks, as one self-contained HTML page.

An engineer reads it to see whether a vehicle's calibration is stable (the bias and scale of a
healthy vehicle move little between versions), why versions were rejected, when a version was
rolled back, and whether the drift checks on later missions are creeping towards the gates.

Inputs are the store's rows as plain dicts (missing keys tolerated):

- versions : ``{"version", "sensor_id", "status", "created_at", "document", "reasons", "run_id"}`` — the
  document is the docs/coefficient-document.md dict (``bias``, ``scale``, ``swing_rad``, ``quality``);
- drift checks : ``{"checked_at", "trial_id", "version", "metrics": {"heading_rms_deg",
  "total_rms_nT", ...}, "flagged", "reasons"}``;
- audit : ``{"at" | "acted_at", "action" ('publish' | 'rollback' …), "actor", "reason",
  "version", "from_version" | "previous_version"}``.

A version row shows the status it was created with (``created_status``, from
:meth:`storage.repositories.versions.VersionRepository.list`) and, separately, its current one
as one badge from its latest audited event: *rolled back* when a ``rollback`` moved the vehicle
away from it (its ``from_version``) and nothing since, *restored by rollback* when a rollback
made it the published one. The quality figures plot what each version's published model
measured: a full-model version has no sphere fit or back-stepping of its own, and its panels
say "not measured for the full model" rather than draw an empty axis.
"""

from __future__ import annotations

import math

import matplotlib.dates as mdates
import numpy as np

from calibration.headline import headline_from_quality
from calibration.names import AXIS_ALIGNED, FULL
from calibration.reasons import upgrade_gates, upgrade_reasons
from reports import plotting as P
from reports._html import (badge, esc, figure_renderer, finite, fmt, fmt_sig, fmt_time, kv_table, page, parse_time,
                           status_kind, table, utc_now)
from reports.champion import candidates_html

SWING_TERMS = ("A", "B", "C", "D", "E")
AXES = ("x", "y", "z")

#: Quality figures plotted across versions: (key in the document's ``quality``, label, unit, gate name).
QUALITY_FIGURES = (
    ("sphere_residual_nT", "sphere-fit |H| residual", "nT", "sphere_residual"),
    ("backstep_final_step_nT", "final return-leg step", "nT", "backstep_converged"),
    ("backstep_passes", "back-stepping passes", "-", None),
    ("swing_residual_deg", "swing-fit heading residual", "deg", "swing_residual"),
    ("validation_heading_rms_deg", "validation heading RMS", "deg", "validation_heading_rms"),
    ("validation_total_rms_nT", "validation |H| RMS", "nT", "validation_total_rms"),
)

#: Drift-check metrics plotted over time: (key in ``metrics``, label, unit).
DRIFT_FIGURES = (("heading_rms_deg", "heading RMS against GPS course", "deg"),
                 ("total_rms_nT", "|H| RMS against IGRF", "nT"))

_MARKERS = {"published": ("o", P.COLORS["published"]), "superseded": ("o", P.COLORS["superseded"]),
            "rejected": ("x", P.COLORS["rejected"]), "rolled_back": ("v", P.COLORS["rolled_back"]),
            "candidate": ("D", P.COLORS["rolled_back"])}


def _d(v) -> dict:
    return v if isinstance(v, dict) else {}


def _num(v):
    return float(v) if finite(v) else None


def _audit_time(row):
    return parse_time(row.get("at") or row.get("acted_at") or row.get("created_at"))


def _from_version(row):
    for k in ("from_version", "previous_version"):
        if row.get(k) is not None:
            return row.get(k)
    return None


def _status_name(value) -> str | None:
    return None if not value else str(value).lower().replace(" ", "_").replace("-", "_")


def last_events(audit) -> dict[str, str]:
    """version (as text) → the latest audited event that changed its status: ``restored`` (a
    rollback made it the published one), ``published`` (a publish did), ``rolled_back`` (a
    rollback moved the vehicle away from it), ``superseded`` (a publish did), ``rejected``."""
    last = {}
    for a in audit_rows(audit):  # oldest first
        action = str(a["action"] or "").lower()
        back = "rollback" in action
        if a["version"] is not None:
            last[str(a["version"])] = "rejected" if action == "reject" else ("restored" if back else "published")
        if a["from_version"] is not None and action != "reject":  # a reject leaves the published one alone
            last[str(a["from_version"])] = "rolled_back" if back else "superseded"
    return last


def now_label(status: str, last_event: str | None) -> str:
    """A version's one current-state label (issue 27: one badge, from its latest event): its
    status, said as ``restored by rollback`` / ``rolled back`` when a rollback made it so."""
    if status == "published":
        return "restored by rollback" if last_event == "restored" else "published"
    if status in ("rolled_back", "rolledback"):
        return "rolled back"
    if status == "superseded":
        return "rolled back" if last_event == "rolled_back" else "superseded"
    if status in _MARKERS:
        return status
    return "superseded" if status not in ("rejected", "failed") else "rejected"


def version_rows(versions, audit=None) -> list[dict]:
    """Versions normalised and sorted by version number, each with ``status`` (its current one),
    ``created_status`` (the one it was created with; None when the row does not say), ``now``
    (:func:`now_label`), ``mark`` ('published', 'superseded', 'rejected', 'rolled_back' or
    'candidate': the figures' marker), ``restored`` (published again by a rollback) and
    ``model`` (the model it publishes)."""
    last = last_events(audit)
    out = []
    for k, v in enumerate(versions or []):
        if not isinstance(v, dict):
            continue
        doc = _d(v.get("document"))
        status = _status_name(v.get("status") or doc.get("status")) or "unknown"
        version = v.get("version", doc.get("version"))
        now = now_label(status, last.get(str(version)))
        out.append({
            "version": version, "status": status, "created_status": _status_name(v.get("created_status")),
            "now": now, "mark": {"restored by rollback": "published", "rolled back": "rolled_back"}.get(now, now),
            "restored": now == "restored by rollback",
            "created_at": parse_time(v.get("created_at") or doc.get("created_at")),
            "run_id": v.get("run_id"), "reasons": v.get("reasons") or [], "document": doc,
            "sensor_id": v.get("sensor_id") or doc.get("sensor_id") or "default",
            "model": doc.get("model") or _d(doc.get("quality")).get("model") or AXIS_ALIGNED,
            "quality": _d(doc.get("quality")), "_order": k,
        })
    out.sort(key=lambda r: (r["version"] if isinstance(r["version"], (int, float)) else math.inf, r["_order"]))
    return out


def coefficient_series(rows) -> dict:
    """Per version (with a time): bias, scale (n, 3) [sensor units (nT⁻¹)], swing A..E [deg],
    times and marks — the data of the coefficient figures."""
    rows = [r for r in rows if r["created_at"] is not None]
    bias = np.full((len(rows), 3), np.nan)
    scale = np.full((len(rows), 3), np.nan)
    swing = np.full((len(rows), 5), np.nan)
    for i, r in enumerate(rows):
        d = r["document"]
        for arr, key in ((bias, "bias"), (scale, "scale")):
            v = d.get(key)
            if isinstance(v, (list, tuple)) and len(v) == 3:
                arr[i] = [float(x) if finite(x) else np.nan for x in v]
        sw = _d(d.get("swing_rad"))
        swing[i] = [math.degrees(sw[k]) if finite(sw.get(k)) else np.nan for k in SWING_TERMS]
    return {"time": [r["created_at"] for r in rows], "version": [r["version"] for r in rows],
            "mark": [r["mark"] for r in rows], "bias": bias, "scale": scale, "swing_deg": swing}


def quality_series(rows, key: str) -> tuple[list, np.ndarray, list]:
    """(times, values, marks) of one quality figure across the versions that have a time."""
    rows = [r for r in rows if r["created_at"] is not None]
    vals = np.array([_num(r["quality"].get(key)) if _num(r["quality"].get(key)) is not None else np.nan
                     for r in rows], dtype=float)
    return [r["created_at"] for r in rows], vals, [r["mark"] for r in rows]


def drift_rows(drift_checks) -> list[dict]:
    """Drift checks normalised and sorted by time (oldest first)."""
    out = []
    for k, c in enumerate(drift_checks or []):
        if not isinstance(c, dict):
            continue
        out.append({"checked_at": parse_time(c.get("checked_at") or c.get("at")), "trial_id": c.get("trial_id"),
                    "version": c.get("version"), "metrics": _d(c.get("metrics")), "flagged": bool(c.get("flagged")),
                    "reasons": c.get("reasons") or [], "_order": k})
    far = parse_time("9999-01-01T00:00:00Z")
    out.sort(key=lambda r: (r["checked_at"] or far, r["_order"]))
    return out


def audit_rows(audit) -> list[dict]:
    out = []
    for k, a in enumerate(audit or []):
        if not isinstance(a, dict):
            continue
        out.append({"at": _audit_time(a), "action": a.get("action"), "actor": a.get("actor"),
                    "reason": a.get("reason"), "version": a.get("version"), "from_version": _from_version(a),
                    "_order": k})
    far = parse_time("9999-01-01T00:00:00Z")
    out.sort(key=lambda r: (r["at"] or far, r["_order"]))
    return out


def _gate_thresholds(rows) -> dict:
    """Gate thresholds by name, from the newest version's quality.gates that states them."""
    for r in reversed(rows):
        gates = r["quality"].get("gates")
        if isinstance(gates, list) and gates:
            return {g["name"]: g["limit"] for g in upgrade_gates(g for g in gates if isinstance(g, dict))}
    return {}


def _naive(ts):
    # matplotlib's date axis: plot UTC datetimes without tzinfo (all times here are UTC).
    return [t.replace(tzinfo=None) for t in ts]


def _scatter_marks(ax, times, values, marks, *, connect=True):
    times = _naive(times)
    values = np.asarray(values, dtype=float)
    if connect:
        keep = [i for i, m in enumerate(marks) if m != "rejected" and np.isfinite(values[i])]
        if len(keep) > 1:
            ax.plot([times[i] for i in keep], values[keep], "-", color="#9aa5b1", lw=1.0, zorder=1)
    for mark, (marker, color) in _MARKERS.items():
        idx = [i for i, m in enumerate(marks) if m == mark and np.isfinite(values[i])]
        if idx:
            ax.plot([times[i] for i in idx], values[idx], marker, color=color, ms=7 if marker != "x" else 8,
                    mew=2 if marker == "x" else 1, ls="none", label=mark.replace("_", " "), zorder=3)


def _rollback_lines(ax, audits):
    first = True
    for a in audits:
        if a["at"] is not None and "rollback" in str(a["action"] or "").lower():
            ax.axvline(a["at"].replace(tzinfo=None), color=P.COLORS["rolled_back"], ls="--", lw=1,
                       label="rollback" if first else None, zorder=0)
            first = False


#: Half-width of the time axis when every point has one time (a single version) [days].
SINGLE_TIME_HALF_SPAN_DAYS = 1.0


def time_span(rows, audits=()) -> tuple | None:
    """(first, last) of the versions' creation times and the audited actions' times, naive
    UTC: the one time axis of every per-version panel, so that an empty panel still shows the
    versions' dates (never matplotlib's 1970 default). None when nothing has a time."""
    times = [r["created_at"] for r in rows if r["created_at"] is not None]
    times += [a["at"] for a in audits if a["at"] is not None]
    return (min(times).replace(tzinfo=None), max(times).replace(tzinfo=None)) if times else None


def _date_axis(ax, span=None):
    """Date ticks; called after plotting. ``span``: the (first, last) times the axis covers
    (default: the plotted data's). One time (one version) gets a ±1 day axis instead of
    matplotlib's default of several years around it."""
    x0, x1 = (mdates.date2num(span[0]), mdates.date2num(span[1])) if span is not None else ax.dataLim.intervalx
    if span is not None and x1 - x0 >= 1e-6:
        pad = 0.03 * (x1 - x0)
        ax.set_xlim(x0 - pad, x1 + pad)
    elif np.isfinite(x0) and np.isfinite(x1) and x1 - x0 < 1e-6:
        ax.set_xlim(x0 - SINGLE_TIME_HALF_SPAN_DAYS, x1 + SINGLE_TIME_HALF_SPAN_DAYS)
    loc = mdates.AutoDateLocator(minticks=3, maxticks=6)
    ax.xaxis.set_major_locator(loc)
    ax.xaxis.set_major_formatter(mdates.ConciseDateFormatter(loc))


def _legend_dedup(fig, axes_list):
    seen = {}
    for ax in axes_list:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(lab, h)
    if seen:
        fig.legend(list(seen.values()), list(seen.keys()), loc="upper center", ncol=len(seen), frameon=False,
                   fontsize=8.5)


@P.style
def fig_coefficients(vehicle_id, rows, audits) -> bytes:
    s = coefficient_series(rows)
    fig, axes = P.new_figure(2, 3, height_in=5.8, top=0.75, wgap=1.0, left=0.95)
    for j, ax_name in enumerate(AXES):
        for r, (key, label, unit) in enumerate((("bias", "bias b", "sensor units"), ("scale", "scale s",
                                                                                     "sensor units/nT"))):
            ax = axes[r, j]
            _scatter_marks(ax, s["time"], s[key][:, j], s["mark"])
            _rollback_lines(ax, audits)
            ax.set_ylabel(f"{label}{ax_name} [{unit}]")
            ax.set_title(f"{vehicle_id}: {label}{ax_name} per version")
            _date_axis(ax, time_span(rows, audits))
    _legend_dedup(fig, axes.flat)
    return P.figure_png(fig)


@P.style
def fig_swing(vehicle_id, rows, audits) -> bytes:
    s = coefficient_series(rows)
    fig, axes = P.new_figure(1, 1, height_in=3.6, right=P.LEGEND_MARGIN_IN)
    ax = axes[0, 0]
    colors = ("#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e")
    times = _naive(s["time"])
    for k, term in enumerate(SWING_TERMS):
        y = s["swing_deg"][:, k]
        ok = [i for i, m in enumerate(s["mark"]) if m != "rejected" and np.isfinite(y[i])]
        if ok:
            ax.plot([times[i] for i in ok], y[ok], "o-", color=colors[k], ms=5, label=term)
        rej = [i for i, m in enumerate(s["mark"]) if m == "rejected" and np.isfinite(y[i])]
        if rej:
            ax.plot([times[i] for i in rej], y[rej], "x", color=colors[k], ms=7, mew=2,
                    label="× rejected version" if k == 0 else None)
    _rollback_lines(ax, audits)
    ax.axhline(0, color="#333", lw=0.6)
    ax.set_ylabel("swing term [deg]")
    ax.set_title(f"{vehicle_id}: swing terms A..E per version (heading correction, eq. 31)")
    _date_axis(ax, time_span(rows, audits))
    P.legend_outside(ax, markerscale=1)
    return P.figure_png(fig)


NOT_MEASURED_FULL = "not measured for the full model"


def unmeasured_note(rows, key: str) -> str | None:
    """What a quality panel says about the versions without a value of ``key``: None when every
    timed version has one; "not measured for the full model" when those without are full-model
    versions (all of them: the panel is empty), naming them when others have values."""
    timed = [r for r in rows if r["created_at"] is not None]
    missing = [r for r in timed if _num(r["quality"].get(key)) is None]
    if not missing:
        return None
    full = [r for r in missing if r["model"] == FULL]
    if len(full) == len(timed):
        return NOT_MEASURED_FULL
    if full:
        return f"v{', v'.join(str(r['version']) for r in full)}: {NOT_MEASURED_FULL}"
    return "not recorded by any version" if len(missing) == len(timed) else None


@P.style
def fig_quality(vehicle_id, rows, audits) -> bytes:
    thresholds = _gate_thresholds(rows)
    span = time_span(rows, audits)
    fig, axes = P.new_figure(2, 3, height_in=5.8, top=0.75, wgap=1.0)
    for ax, (key, label, unit, gate) in zip(axes.flat, QUALITY_FIGURES):
        times, vals, marks = quality_series(rows, key)
        if key == "backstep_final_step_nT":
            vals = np.abs(vals)
            label = "|final return-leg step|"
        _scatter_marks(ax, times, vals, marks)
        _rollback_lines(ax, audits)
        thr = thresholds.get(gate) if gate else None
        if finite(thr) and np.isfinite(vals).any():
            ax.axhline(float(thr), color=P.COLORS["fail"], ls=":", lw=1.2, label="gate limit")
        note = unmeasured_note(rows, key)
        if note is not None:
            empty = not np.isfinite(vals).any()
            ax.text(0.5, 0.5 if empty else 0.04, note, transform=ax.transAxes, ha="center",
                    va="center" if empty else "bottom", fontsize=9 if empty else 7.5, color="#555", wrap=True)
            if empty:
                ax.set_yticks([])
        ax.set_ylabel(f"{label} [{unit}]")
        ax.set_title(f"{label} per version")
        ax.set_ylim(bottom=0)
        _date_axis(ax, span)
    _legend_dedup(fig, axes.flat)
    return P.figure_png(fig)


@P.style
def fig_drift(vehicle_id, drifts, rows, audits) -> bytes:
    fig, axes = P.new_figure(1, 2, height_in=3.8, top=0.75, wgap=1.0)
    thresholds = _gate_thresholds(rows)
    gate_of = {"heading_rms_deg": "validation_heading_rms", "total_rms_nT": "validation_total_rms"}
    timed = [d for d in drifts if d["checked_at"] is not None]
    for ax, (key, label, unit) in zip(axes[0], DRIFT_FIGURES):
        t = _naive([d["checked_at"] for d in timed])
        v = np.array([_num(d["metrics"].get(key)) if _num(d["metrics"].get(key)) is not None else np.nan
                      for d in timed])
        ok = [i for i, d in enumerate(timed) if not d["flagged"] and np.isfinite(v[i])]
        bad = [i for i, d in enumerate(timed) if d["flagged"] and np.isfinite(v[i])]
        if len(t):
            ax.plot(t, v, "-", color="#9aa5b1", lw=1, zorder=1)
        if ok:
            ax.plot([t[i] for i in ok], v[ok], "o", color=P.COLORS["pass"], label="drift check ok", zorder=3)
        if bad:
            ax.plot([t[i] for i in bad], v[bad], "X", color=P.COLORS["fail"], ms=9, label="drift check flagged",
                    zorder=3)
        first = True
        for r in rows:
            if r["mark"] in ("published", "superseded", "rolled_back") and r["created_at"] is not None:
                ax.axvline(r["created_at"].replace(tzinfo=None), color="#2166ac", lw=0.8, alpha=0.5,
                           label="new version" if first else None, zorder=0)
                first = False
        _rollback_lines(ax, audits)
        thr = thresholds.get(gate_of[key])
        if finite(thr):
            ax.axhline(float(thr), color=P.COLORS["fail"], ls=":", lw=1.2, label="gate limit")
        ax.set_ylabel(f"{label} [{unit}]")
        ax.set_title(f"{vehicle_id}: drift checks — {label}")
        ax.set_ylim(bottom=0)
        _date_axis(ax)
    _legend_dedup(fig, axes.flat)
    return P.figure_png(fig)


def _figure_set(vehicle_id, versions, drift_checks, audit):
    rows = version_rows(versions, audit)
    drifts = drift_rows(drift_checks)
    audits = audit_rows(audit)
    out = []
    timed = [r for r in rows if r["created_at"] is not None]

    def add(name, title, caption, fn, *args):
        try:
            png = fn(*args)
        except Exception as e:  # one figure failing must not cost the page
            png = P.message_figure(title, f"figure could not be drawn: {type(e).__name__}: {e}")
            caption = f"<b>Figure could not be drawn</b> ({esc(type(e).__name__)}: {esc(e)}). " + caption
        out.append((name, title, png, caption))

    if timed:
        add("coefficients", "Bias and scale per version",
            "Each axis' bias and scale against the version's creation time. Green: the published version; grey: "
            "superseded; orange ▼: rolled back; red ×: rejected (never served). Dashed orange lines mark "
            "rollbacks. The grey line joins the accepted versions.", fig_coefficients, vehicle_id, rows, audits)
        add("swing", "Swing terms per version",
            "The heading-correction terms A..E in degrees; A carries declination and mounting misalignment.",
            fig_swing, vehicle_id, rows, audits)
        add("quality", "Quality figures per version",
            "The figures the gates judge, per version, with the gate limits (dotted red) where the documents "
            "state them.", fig_quality, vehicle_id, rows, audits)
    if any(d["checked_at"] is not None for d in drifts):
        add("drift", "Drift checks",
            "Each drift check applies the version in service to a later trial (a mission) and compares heading "
            "with GPS course and |H| with IGRF; flagged checks (red ×) call for a new calibration. Blue lines "
            "mark new versions.", fig_drift, vehicle_id, drifts, rows, audits)
    return rows, drifts, audits, out


def history_figures(vehicle_id: str, versions: list[dict], drift_checks: list[dict], audit: list[dict]) -> dict:
    """Every figure of the history report as PNG bytes, by name ("coefficients", "swing",
    "quality", "drift"); figures without data are left out."""
    return {name: png for name, _, png, _ in _figure_set(vehicle_id, versions, drift_checks, audit)[3]}


def _status_badge(status) -> str:
    if status is None:
        return '<span class="muted">—</span>'
    label = str(status).replace("_", " ")
    return badge(label, status_kind(status) if status != "superseded" else "")


def _now_badge(r) -> str:
    """The version's one current-state badge (:func:`now_label`)."""
    kind = {"restored by rollback": "warn", "superseded": ""}.get(r["now"], status_kind(r["mark"]))
    return badge(r["now"], kind)


def _coefficients_cell(r) -> str:
    """b and s (axis-aligned) or b and W (full) of a version, a line each [sensor units; sensor
    units/nT; nT/sensor unit]."""
    d = r["document"]
    b = d.get("bias") or [None] * 3
    lines = [f"b {', '.join(fmt(v, 1) for v in b)}"]
    if r["model"] == FULL and isinstance(d.get("soft_iron"), list):
        lines.append("W diag " + ", ".join(fmt_sig(row[i], 5) if isinstance(row, list) and len(row) > i else "—"
                                           for i, row in enumerate(d["soft_iron"][:3])))
    else:
        lines.append(f"s {', '.join(fmt_sig(v, 5) for v in (d.get('scale') or [None] * 3))}")
    return "<br>".join(f'<span class="nowrap">{esc(x)}</span>' for x in lines)


def _swing_cell(sw: dict) -> str:
    terms = [f"{k} {fmt(math.degrees(sw[k]), 2)}" for k in SWING_TERMS if finite(sw.get(k))]
    return " ".join(f'<span class="nowrap">{esc(t)}</span>' for t in terms)


def _paper_figure_cell(r, key: str) -> str:
    """A figure only the axis-aligned model's steps measure (sphere residual, final step)."""
    v = _num(r["quality"].get(key))
    if v is None and r["model"] == FULL:
        return '<span class="muted wrap">not measured (full)</span>'
    return esc(fmt(v, 1))


def _versions_table(rows) -> str:
    if not rows:
        return '<p class="note">No coefficient versions.</p>'
    out, classes = [], []
    for r in reversed(rows):  # newest first
        q = r["quality"]
        gates = upgrade_gates(g for g in (q.get("gates") if isinstance(q.get("gates"), list) else [])
                              if isinstance(g, dict))
        failed = [g["name"] for g in gates if not g["passed"]]
        reasons = [x.message for x in upgrade_reasons(r["reasons"])]
        created = fmt_time(r["created_at"]).split(" ", 1)
        out.append([esc(r["version"]), f'{esc(r["sensor_id"])}<br><span class="muted">{esc(r["model"])}</span>',
                    f'<span class="nowrap">{"<br>".join(esc(x) for x in created)}</span>',
                    _status_badge(r["created_status"]), _now_badge(r),
                    f'<span class="mono nowrap">{esc(r["run_id"])}</span>',
                    _coefficients_cell(r), _swing_cell(_d(r["document"].get("swing_rad"))), esc(_heading_cell(q)),
                    _paper_figure_cell(r, "sphere_residual_nT"), _paper_figure_cell(r, "backstep_final_step_nT"),
                    esc("; ".join(str(x) for x in reasons if x) or ("failed: " + ", ".join(failed) if failed else "")),
                    ])
        classes.append({"rejected": "fail", "rolled_back": "warn", "published": "best", "candidate": "warn"
                        }.get(r["mark"], ""))
    return (table(["version", "sensor<br>model", "created", "created as", "now", "run", "coefficients",
                   "swing [deg]", "val. heading RMS [deg]", "sphere residual<br>[nT]", "final step<br>[nT]", "reasons"],
                  out, numeric=(0, 9, 10), row_classes=classes)
            + '<p class="note">"created as": the status the version was created with; "now": its current one, '
            "from its latest publish or rollback. Coefficients: b the bias [sensor units], s the axis-aligned scale "
            "[sensor units/nT] or, for the full model, the diagonal of W [nT/sensor unit].</p>")


def _heading_cell(quality: dict) -> str:
    """The version's validation heading RMS [deg]: its published model's, the other model's beside it."""
    h = headline_from_quality(quality)
    if h is None or h.other is None:
        return fmt(quality.get("validation_heading_rms_deg"), 2)
    return f"{fmt(h.published.heading_rms_deg, 2)} ({h.published.model}; {h.other.model} {fmt(h.other.heading_rms_deg, 2)})"


def _drift_table(drifts) -> str:
    if not drifts:
        return '<p class="note">No drift checks yet.</p>'
    rows, classes = [], []
    for d in reversed(drifts):  # newest first
        m = d["metrics"]
        rows.append([esc(fmt_time(d["checked_at"])), f'<span class="mono">{esc(d["trial_id"])}</span>', esc(d["version"]),
                     esc(fmt(m.get("heading_rms_deg"), 2)), esc(fmt(m.get("heading_max_deg"), 2)),
                     esc(fmt(m.get("total_rms_nT"), 1)),
                     badge("flagged", "bad") if d["flagged"] else badge("ok", "ok"),
                     esc("; ".join(x.message for x in upgrade_reasons(d["reasons"]))),
                     ])
        classes.append("fail" if d["flagged"] else "")
    return table(["checked", "trial", "version", "heading RMS [deg]", "heading max [deg]", "|H| RMS [nT]", "result",
                  "reasons"], rows, numeric=(2, 3, 4, 5), row_classes=classes)


def _audit_table(audits) -> str:
    if not audits:
        return '<p class="note">No publish or rollback actions recorded.</p>'
    rows = [[esc(fmt_time(a["at"])), esc(a["action"]), esc(a["actor"]), esc(a["version"]),
             esc("" if a["from_version"] is None else a["from_version"]), esc(a["reason"])] for a in reversed(audits)]
    classes = ["warn" if "rollback" in str(a["action"] or "").lower() else "" for a in reversed(audits)]
    return table(["when", "action", "actor", "version", "from version", "reason"], rows, numeric=(3, 4),
                 row_classes=classes)


def history_report_html(vehicle_id: str, versions: list[dict], drift_checks: list[dict], audit: list[dict], *,
                        now=None) -> str:
    """The vehicle history report as one self-contained HTML page.

    Parameters
    ----------
    vehicle_id : str
    versions : list of version rows (see the module docstring), any order
    drift_checks : list of drift-check rows, any order
    audit : list of publish / rollback rows, any order
    now : datetime or ISO string, optional — "now" for the age of the version in service
    """
    rows, drifts, audits, figs = _figure_set(vehicle_id, versions, drift_checks, audit)
    now = parse_time(now) or utc_now()
    current = [r for r in rows if r["status"] == "published"]
    cur = current[-1] if current else None
    last_drift = drifts[-1] if drifts else None
    n_rej = sum(r["mark"] == "rejected" for r in rows)
    n_rb = sum(1 for a in audits if "rollback" in str(a["action"] or "").lower())
    if cur is not None:
        since = cur["created_at"]
        for a in audits:  # in service since its latest publish / rollback to it
            if a["at"] is not None and str(a["version"]) == str(cur["version"]):
                since = a["at"]
        age = (now - since).total_seconds() / 86400.0 if since is not None else None
        headline = headline_from_quality(cur["quality"])
        heading = (headline.heading_text() if headline is not None
                   else f'{fmt(cur["quality"].get("validation_heading_rms_deg"), 2)}°')
        head = (f'<div class="verdict ok"><h2>Version {esc(cur["version"])} in service</h2><p>Published '
                f'{esc(fmt_time(since))} ({esc(fmt(age, 0))} days ago); validation heading RMS '
                f'{esc(heading)}.</p></div>')
    else:
        head = ('<div class="verdict bad"><h2>No published version</h2><p>The vehicle has no coefficients in '
                "service.</p></div>")
    if last_drift is not None and last_drift["flagged"]:
        head += (f'<div class="verdict bad"><h2>Last drift check flagged</h2><p>{esc(fmt_time(last_drift["checked_at"]))}, '
                 f'trial {esc(last_drift["trial_id"])}: '
                 f'{esc("; ".join(x.message for x in upgrade_reasons(last_drift["reasons"])))}'
                 "</p></div>")
    pending = [r for r in rows if r["mark"] == "candidate"]
    if pending:  # issue 17: passed their gates, not served, awaiting an engineer
        head += (f'<div class="verdict warn" id="candidates"><h2>{len(pending)} candidate version(s) awaiting an '
                 f"engineer</h2>{candidates_html(pending)}</div>")
    summary = kv_table([("vehicle", vehicle_id), ("versions", f"{len(rows)} ({n_rej} rejected)"),
                        ("rollbacks", n_rb), ("drift checks", f"{len(drifts)} ({sum(d['flagged'] for d in drifts)} flagged)"),
                        ("last drift check", fmt_time(last_drift["checked_at"]) if last_drift else "—")])
    fig = figure_renderer(figs)

    body = (f"<h1>Calibration history — vehicle {esc(vehicle_id)}</h1>"
            f'<p class="sub">Every coefficient version, its quality figures and status, the drift checks on later '
            f"trials, and the publish / rollback log.</p>{head}{summary}"
            f'<section id="coefficients"><h2>Coefficients across versions</h2>{fig("coefficients")}{fig("swing")}</section>'
            f'<section id="quality"><h2>Quality across versions</h2>{fig("quality")}</section>'
            f'<section id="versions"><h2>Versions (newest first)</h2>{_versions_table(rows)}</section>'
            f'<section id="drift"><h2>Drift checks</h2>{fig("drift")}{_drift_table(drifts)}</section>'
            f'<section id="audit"><h2>Publish and rollback log</h2>{_audit_table(audits)}</section>')
    return page(f"Calibration history — {vehicle_id}", body, generated_at=now)
