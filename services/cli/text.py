"""What the ``magcal`` commands print for people: the calibration summary and the rows of the
``history`` and ``fleet`` tables (one meaning per column, ages in hours or days).

``--json`` output is not built here: it stays the store's records as they are.
May import: calibration (names, reasons: reading old reasons), the standard library.
"""

from __future__ import annotations

import json

from calibration.names import AXIS_ALIGNED, FULL
from calibration.reasons import upgrade_gates, upgrade_reasons

#: Most failed gates listed one per line in the summary (the rest are counted).
MAX_GATE_LINES = 10

FLEET_COLUMNS = {"vehicle_id": "vehicle", "sensor_id": "sensor", "current_version": "published", "age": "age", "latest_version": "latest",
                 "n_versions": "versions", "n_trials": "trials", "heading_rms_deg": "heading RMS [deg]",
                 "last_drift": "last drift check", "candidates": "candidates", "fresh": "fresh"}


def age_text(age_days: float | None) -> str:
    """An age as people read it: ``5.3 h`` under two days, else ``2.1 d`` (one decimal); '' for None."""
    if age_days is None:
        return ""
    hours = age_days * 24.0
    return f"{hours:.1f} h" if hours < 48.0 else f"{age_days:.1f} d"


def _number(value, unit: str = "", digits: int = 3) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return "n/a" if value is None else str(value)
    return f"{value:.{digits}g}{(' ' + unit) if unit else ''}"


def _gate_line(gate: dict) -> str:
    name = gate.get("name", "?")
    value, limit = gate.get("value"), gate.get("limit")
    if value is None and limit is None:
        return f"  - {name}: {gate.get('message', '')}".rstrip()
    return f"  - {name}: {_number(value)} (limit {_number(limit)}) — {gate.get('message', '')}".rstrip(" —")


def calibration_summary_text(outcome: dict, *, home: str | None = None) -> str:
    """A calibration's outcome in at most ~20 lines: outcome, version, model, validation heading
    RMS [deg] (and the other model's, when both were fitted), the back-stepping, each failed gate
    with its value and limit, and the command that writes the run's report."""
    doc = outcome.get("document") or {}
    quality = doc.get("quality") or {}
    run_id = outcome.get("run_id") or doc.get("run_id")
    status = outcome.get("status") or doc.get("status")
    vehicle = outcome.get("vehicle_id") or doc.get("vehicle_id")
    word = "PUBLISHED" if status == "published" else "REJECTED" if status == "rejected" else str(status).upper()
    lines = [f"{vehicle}: calibration {word} as version {outcome.get('version', doc.get('version'))} (run {run_id})"]
    if outcome.get("reused"):
        lines.append("  these inputs were calibrated before: nothing new was stored")
    model = doc.get("model")
    lines.append(f"  model: {model if model else 'none (a step refused the data)'}")
    choice = quality.get("model_choice") or {}
    rms = quality.get("validation_heading_rms_deg")
    if rms is not None:
        other = [f"{name} {_number((choice.get(name) or {}).get('heading_rms_deg'), 'deg')}"
                 for name in (AXIS_ALIGNED, FULL) if name != model and isinstance(choice.get(name), dict)
                 and (choice.get(name) or {}).get("heading_rms_deg") is not None]
        lines.append(f"  validation heading RMS: {_number(rms, 'deg')}" + (f" (other model: {other[0]})" if other else ""))
    if quality.get("backstep_passes") is not None:
        lines.append(f"  back-stepping: {quality['backstep_passes']} pass(es), final step "
                     f"{_number(quality.get('backstep_final_step_nT'), 'nT')}"
                     + ("" if quality.get("backstep_converged", True) else " (NOT converged)"))
    gates = upgrade_gates(g for g in quality.get("gates") or [] if isinstance(g, dict))
    failed = [g for g in gates if not g.get("passed")]
    if failed:
        lines.append(f"  failed: {len(failed)} of {len(gates)} gate(s)" if len(gates) > len(failed)
                     else f"  failed: {failed[0].get('name')}" if len(failed) == 1 else f"  failed: {len(failed)} gates")
        lines += [_gate_line(g) for g in failed[:MAX_GATE_LINES]]
        if len(failed) > MAX_GATE_LINES:
            lines.append(f"  … and {len(failed) - MAX_GATE_LINES} more (magcal runs --json)")
    elif gates:
        lines.append(f"  gates: all {len(gates)} passed")
    elif outcome.get("reasons"):
        lines += [f"  - {r.message}" for r in upgrade_reasons(outcome["reasons"][:MAX_GATE_LINES])]
    comparison = quality.get("champion_comparison")
    if isinstance(comparison, dict) and comparison.get("summary"):
        lines.append(f"  champion/challenger: {comparison['summary']}")
    if status == "candidate":
        version = outcome.get("version", doc.get("version"))
        lines.append(f"  publish it: magcal publish --vehicle {vehicle} --version {version} --reason TEXT; "
                     f"or reject it: magcal reject --vehicle {vehicle} --version {version} --reason TEXT")
    if run_id:
        where = f" --home {home}" if home else ""
        lines.append(f"  report: magcal report {run_id} -o {run_id}.html{where}")
    if status != "published":
        lines.append(f"  {vehicle} keeps its published version, if it has one (magcal coefficients --vehicle {vehicle})")
    return "\n".join(lines)


def _joined(value) -> str:
    if value is None:
        return ""
    if isinstance(value, (list, tuple)):
        return "; ".join(str(v) for v in value)
    text = str(value)
    if text.startswith("[") and text.endswith("]"):  # a JSON list as the catalog stores it
        try:
            items = json.loads(text)
        except ValueError:
            return text
        if isinstance(items, list):
            return "; ".join(str(v) for v in items)
    return text


def history_rows(events: list[dict]) -> list[dict]:
    """The ``history`` table (``sensor``: the magnetometer of a version's events): ``status`` only ever a run's, version's or drift check's status
    (never a trial kind), ``detail`` the rest in words (a trial's kind and file, an action's
    'from version N' and reason, reasons joined with '; ', never ``[]``)."""
    rows = []
    for e in events:
        row = dict(e, sensor=e.get("sensor_id"))
        event = e.get("event")
        if event == "trial_ingested":
            row["status"] = None
            row["detail"] = " ".join(x for x in (f"{e.get('status')} trial" if e.get("status") else "",
                                                   f"from {e['detail']}" if e.get("detail") else "") if x)
        elif event not in ("run", "version_created", "drift_check", "comparison"):  # audited actions: publish, rollback …
            previous, reason = e.get("status"), _joined(e.get("detail"))
            row["status"] = None
            row["detail"] = ", ".join(x for x in (previous, f"by {e['actor']}" if e.get("actor") else "", reason) if x)
        else:
            row["detail"] = _joined(e.get("detail"))
        rows.append(row)
    return rows


def fleet_rows(summary: list[dict]) -> list[dict]:
    """The ``fleet`` table's rows under :data:`FLEET_COLUMNS`' headings."""
    rows = []
    for v in summary:
        drift = ""
        if v.get("last_drift_at"):
            drift = ("FLAGGED " if v.get("last_drift_flagged") else "ok ") + str(v["last_drift_at"])[:16].replace("T", " ")
        rms = v.get("validation_heading_rms_deg")
        row = {"vehicle_id": v.get("vehicle_id"), "sensor_id": v.get("sensor_id") or "default",
               "current_version": v.get("current_version"),
               "age": age_text(v.get("age_days")), "latest_version": v.get("latest_version"),
               "n_versions": v.get("n_versions"), "n_trials": v.get("n_trials"),
               "heading_rms_deg": "" if rms is None else f"{rms:.2f}", "last_drift": drift,
               "candidates": ", ".join(f"v{c['version']}" for c in v.get("candidates") or []),
               "fresh": {True: "yes", False: "NOT FRESH", None: ""}[v.get("fresh")]}
        rows.append({FLEET_COLUMNS[k]: val for k, val in row.items()})
    return rows


def processing_summary_text(processing: dict) -> str:
    """One line for what ``ingest --process`` did (``--json`` prints the whole outcome)."""
    action = processing.get("action")
    if action == "drift_checked":
        drift = processing.get("drift") or {}
        if drift.get("skipped"):
            return f"processing: drift check skipped: {drift.get('reason', '')}"
        verdict = "FLAGGED" if drift.get("flagged") else "within the thresholds"
        rms = (drift.get("metrics") or {}).get("heading_rms_deg")
        figure = f", heading RMS {rms:.2f} deg" if isinstance(rms, (int, float)) else ""
        return f"processing: drift check {drift.get('check_id')} of version {drift.get('version')}: {verdict}{figure}"
    if action == "calibrated":
        c = processing.get("calibration") or {}
        return f"processing: calibrated, version {c.get('version')} {c.get('status')} (run {c.get('run_id')})"
    if action == "already_calibrated":
        return (f"processing: this trial set was calibrated before (version {processing.get('version')}, "
                f"{processing.get('status')})")
    return f"processing: {action}" + (f": {processing['reason']}" if processing.get("reason") else "")


__all__ = ["age_text", "calibration_summary_text", "processing_summary_text", "history_rows", "fleet_rows",
           "FLEET_COLUMNS"]
