"""The fleet page: every vehicle's coefficients in service, their age and quality, and the last
drift check — worst first, so the vehicles that need attention are at the top.

"Worst" (:func:`worst_first_key`), in order:

1. a flagged last drift check (the coefficients in service no longer fit the vehicle);
2. no published version (the vehicle has no coefficients to fetch);
3. the largest heading RMS — the larger of the version's validation heading RMS and the last
   drift check's heading RMS (the worst heading error known for what the vehicle uses); a
   vehicle whose heading RMS is unknown ranks before those with a known one (unknown is not
   good);
4. then the oldest version, then the vehicle id.

Rows are the store's fleet summary as plain dicts: ``vehicle_id``, ``version`` (or
``current_version``), ``published_at`` (or ``current_since`` / ``current_created_at``),
``age_days`` (computed from ``published_at`` and ``now`` when absent),
``validation_heading_rms_deg``, ``last_drift_check_at`` (or ``last_drift_at``),
``last_drift_heading_rms_deg``, ``last_drift_flagged``, ``last_drift_reasons``; ``fresh`` and
``fresh_until`` (issue 25: a vehicle without an unexpired freshness statement is marked "not fresh").
"""

from __future__ import annotations

import math

import numpy as np

from calibration.headline import headline_from_quality
from calibration.reasons import upgrade_reasons
from reports import plotting as P
from reports._html import badge, esc, figure_html, finite, fmt, fmt_time, page, parse_time, table, utc_now

#: The validation heading-RMS gate (calibration.gates.GateSettings.max_heading_rms_deg) [deg]:
#: drawn on the figure and used to highlight rows.
HEADING_RMS_LIMIT_DEG = 2.0
#: The figure draws the worst this many vehicles (the table lists every one): a bar per vehicle
#: of a fleet of a thousand is unreadable in a page, and drawing it takes minutes (issue 28).
FIGURE_VEHICLES = 40


def _first(row, *keys):
    for k in keys:
        if row.get(k) is not None:
            return row.get(k)
    return None


def fleet_rows(summary, *, now=None) -> list[dict]:
    """The summary rows normalised (aliases resolved, age computed) and sorted worst first."""
    now = parse_time(now) or utc_now()
    out = []
    for row in summary or []:
        if not isinstance(row, dict):
            continue
        published = parse_time(_first(row, "published_at", "current_since", "current_created_at"))
        age = row.get("age_days")
        if not finite(age):
            age = (now - published).total_seconds() / 86400.0 if published is not None else None
        drift_metrics = row.get("last_drift_metrics") if isinstance(row.get("last_drift_metrics"), dict) else {}
        drift_rms = _first(row, "last_drift_heading_rms_deg") if finite(row.get("last_drift_heading_rms_deg")) else (
            drift_metrics.get("heading_rms_deg") if finite(drift_metrics.get("heading_rms_deg")) else None)
        val_rms = row.get("validation_heading_rms_deg") if finite(row.get("validation_heading_rms_deg")) else None
        known = [v for v in (val_rms, drift_rms) if v is not None]
        reasons = row.get("last_drift_reasons")
        out.append({
            "vehicle_id": str(row.get("vehicle_id") or "(unknown)"),
            "sensor_id": str(row.get("sensor_id") or "default"),
            "version": _first(row, "version", "current_version"),
            "published_at": published,
            "age_days": float(age) if finite(age) else None,
            "validation_heading_rms_deg": val_rms,
            "last_drift_check_at": parse_time(_first(row, "last_drift_check_at", "last_drift_at")),
            "last_drift_heading_rms_deg": drift_rms,
            "last_drift_flagged": bool(row.get("last_drift_flagged")),
            "last_drift_reasons": [r.to_dict() for r in upgrade_reasons(reasons or None)],
            "worst_heading_rms_deg": max(known) if known else None,
            "headline": headline_from_quality(row.get("quality")),
            "candidates": [c.get("version") for c in row.get("candidates") or [] if isinstance(c, dict)],
            # issue 25: False when the vehicle holds no unexpired freshness statement (None: unknown)
            "fresh": row.get("fresh") if isinstance(row.get("fresh"), bool) else None,
            "fresh_until": parse_time(row.get("fresh_until")),
        })
    out.sort(key=worst_first_key)
    return out


def _heading_cell(row: dict) -> str:
    """The version in service's validation heading RMS [deg], with its model and the other
    model's figure beside it when both were fitted."""
    h = row.get("headline")
    if h is None or h.other is None:
        return fmt(row["validation_heading_rms_deg"], 2)
    return (f"{fmt(h.published.heading_rms_deg, 2)} ({h.published.model}; {h.other.model} "
            f"{fmt(h.other.heading_rms_deg, 2)})")


def worst_first_key(row: dict) -> tuple:
    """Sort key putting the vehicles that need attention first (see the module docstring)."""
    rms = row.get("worst_heading_rms_deg")
    age = row.get("age_days")
    return (0 if row.get("last_drift_flagged") else 1,
            0 if row.get("version") is None else 1,
            -(rms if finite(rms) else math.inf),
            -(age if finite(age) else math.inf),
            str(row.get("vehicle_id")))


@P.style
def fig_fleet(rows) -> bytes:
    n = max(1, len(rows))
    height = min(14.0, 1.4 + 0.28 * n)
    fig, axes = P.new_figure(1, 2, height_in=height, left=1.5, wgap=1.6, top=0.45, bottom=0.6)
    ax0, ax1 = axes[0]
    y = np.arange(len(rows))[::-1]  # worst at the top
    labels = [r["vehicle_id"] for r in rows]
    val = np.array([r["validation_heading_rms_deg"] if r["validation_heading_rms_deg"] is not None else np.nan
                    for r in rows])
    drift = np.array([r["last_drift_heading_rms_deg"] if r["last_drift_heading_rms_deg"] is not None else np.nan
                      for r in rows])
    colors = [P.COLORS["fail"] if r["last_drift_flagged"] else ("#7f7f7f" if r["version"] is None else P.COLORS["after"])
              for r in rows]
    ax0.barh(y + 0.18, np.nan_to_num(val), height=0.36, color=colors, label="validation heading RMS")
    ax0.barh(y - 0.18, np.nan_to_num(drift), height=0.36, color=colors, alpha=0.45, hatch="//",
             label="last drift check heading RMS")
    ax0.axvline(HEADING_RMS_LIMIT_DEG, color=P.COLORS["fail"], ls=":", label=f"gate {HEADING_RMS_LIMIT_DEG:g}°")
    for yy, r in zip(y, rows):
        if r["version"] is None:
            ax0.text(0.02, yy, "no published version", va="center", fontsize=8, color="#555",
                     transform=ax0.get_yaxis_transform())
    ax0.set_yticks(y, labels)
    ax0.set_xlabel("heading RMS against GPS course [deg]")
    ax0.set_title("Heading RMS per vehicle (worst first; red = drift flagged, grey = no version)")
    ax0.legend(loc="lower right", fontsize=7.5)
    age = np.array([r["age_days"] if r["age_days"] is not None else np.nan for r in rows])
    ax1.barh(y, np.nan_to_num(age), color=colors)
    ax1.set_yticks(y, labels)
    ax1.set_xlabel("age of the version in service [days]")
    ax1.set_title("Age of the coefficients in service")
    for ax in (ax0, ax1):
        ax.set_ylim(-0.7, len(rows) - 0.3)
        ax.grid(axis="y", visible=False)
    return P.figure_png(fig)


def fleet_figures(summary: list[dict], *, now=None) -> dict[str, bytes]:
    """The fleet page's figure as PNG bytes: {"fleet": ...} (nothing for an empty fleet): the
    worst :data:`FIGURE_VEHICLES` vehicles."""
    rows = fleet_rows(summary, now=now)
    return {"fleet": fig_fleet(rows[:FIGURE_VEHICLES])} if rows else {}


def fleet_report_html(summary: list[dict], *, now=None) -> str:
    """The fleet page as one self-contained HTML page, vehicles worst first.

    summary : the store's fleet summary rows (see the module docstring); now : datetime or ISO
    string for the ages (default: the current time).
    """
    now_dt = parse_time(now) or utc_now()
    rows = fleet_rows(summary, now=now_dt)
    html_rows, classes = [], []
    for r in rows:
        state = []
        if r["last_drift_flagged"]:
            state.append(badge("drift flagged", "bad"))
        if r["version"] is None:
            state.append(badge("no published version", "bad"))
        if finite(r["worst_heading_rms_deg"]) and r["worst_heading_rms_deg"] > HEADING_RMS_LIMIT_DEG:
            state.append(badge(f"heading RMS > {HEADING_RMS_LIMIT_DEG:g}°", "warn"))
        if r["candidates"]:  # issue 17: not served until an engineer decides
            state.append(badge("candidate " + ", ".join(f"v{v}" for v in r["candidates"]) + " awaits review", "warn"))
        if r["fresh"] is False:  # issue 25: not hearing from the server (no link, or frozen in the path)
            state.append(badge("not fresh (never polled)" if r["fresh_until"] is None
                               else f"not fresh (expired {fmt_time(r['fresh_until'])})", "warn"))
        if not state:
            state.append(badge("ok", "ok"))
        html_rows.append([
            esc(r["vehicle_id"] if r["sensor_id"] == "default" else f"{r['vehicle_id']} · {r['sensor_id']}"),
            esc("—" if r["version"] is None else r["version"]), " ".join(state),
            esc(fmt_time(r["published_at"])), esc(fmt(r["age_days"], 1)),
            esc(_heading_cell(r)), esc(fmt_time(r["last_drift_check_at"])),
            esc(fmt(r["last_drift_heading_rms_deg"], 2)),
            esc("; ".join(x["message"] for x in r["last_drift_reasons"])),
        ])
        classes.append("fail" if r["last_drift_flagged"] or r["version"] is None else (
            "warn" if finite(r["worst_heading_rms_deg"]) and r["worst_heading_rms_deg"] > HEADING_RMS_LIMIT_DEG else ""))
    n_flag = sum(r["last_drift_flagged"] for r in rows)
    n_none = sum(r["version"] is None for r in rows)
    kind = "bad" if n_flag or n_none else "ok"
    verdict = (f'<div class="verdict {kind}"><h2>{len(rows)} vehicles: {n_flag} with a flagged drift check, '
               f"{n_none} without a published version</h2><p>Sorted worst first: flagged drift, then no published "
               "version, then the largest heading RMS (validation or last drift check, whichever is larger), then "
               "the oldest version.</p></div>")
    figs = fleet_figures(summary, now=now_dt)
    shown = (f"The {FIGURE_VEHICLES} worst of the {len(rows)} rows of the table, worst at the top. "
             if len(rows) > FIGURE_VEHICLES else "")
    fig_html = (figure_html("fleet", figs["fleet"], shown + "Solid bars: the validation heading RMS of the version "
                            "in service; hatched: the last drift check's. The dotted line is the heading gate.",
                            "Fleet heading quality and coefficient age") if figs else "")
    body = (f"<h1>Fleet calibration status</h1><p class=\"sub\">As of {esc(fmt_time(now_dt))}.</p>{verdict}"
            + (table(["vehicle", "version", "state", "published", "age [days]", "validation heading RMS [deg]",
                      "last drift check", "drift heading RMS [deg]", "drift reasons"], html_rows,
                     numeric=(1, 4, 5, 7), row_classes=classes) if rows else '<p class="note">No vehicles.</p>')
            + fig_html)
    return page("Fleet calibration status", body, generated_at=now_dt)
