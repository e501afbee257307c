"""Prefect artifacts of each run, under stable keys so that runs of one vehicle line up:
``calibration-<vehicle>`` (coefficients and quality, markdown), ``backstep-<vehicle>`` (every
back-stepping pass, a table), ``drift-<vehicle>`` (a drift check, markdown).

The markdown is built by plain functions (testable without Prefect).
May import: storage, prefect, the standard library.
"""

from __future__ import annotations

import math
import re

from prefect.artifacts import create_markdown_artifact, create_table_artifact
from calibration.reasons import upgrade_gates


def artifact_key(prefix: str, vehicle_id: str) -> str:
    """Prefect artifact keys allow lower-case letters, digits and dashes only."""
    return f"{prefix}-" + re.sub(r"[^a-z0-9-]+", "-", vehicle_id.lower()).strip("-")


def _fmt(value, digits: int = 5) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return "—" if not math.isfinite(value) else f"{value:.{digits}g}"
    return str(value).replace("|", "\\|")


def calibration_markdown(outcome: dict) -> str:
    """The run's outcome: status, coefficients, quality figures and gates as markdown tables."""
    doc = outcome.get("document") or {}
    quality = doc.get("quality") or {}
    lines = [f"# {outcome['vehicle_id']} — version {outcome.get('version')} **{outcome.get('status')}**", "",
             f"Calibration run `{outcome.get('run_id')}`" + (" (inputs calibrated before: version reused)"
                                                            if outcome.get("reused") else ""), ""]
    if outcome.get("reasons"):
        lines += ["Reasons:", ""] + [f"- `{r['code']}` {r['message']}" for r in outcome["reasons"]] + [""]
    if doc.get("model"):
        choice = quality.get("model_choice") or {}
        lines += [f"Model **{doc['model']}**" + (f" — {choice['reason']}" if choice.get("reason") else ""), ""]
    if doc.get("soft_iron") is not None:
        lines += ["| W [nT / sensor unit] | x | y | z |", "|---|---|---|---|"]
        lines += [f"| {a} | " + " | ".join(_fmt(v, 6) for v in row) + " |" for a, row in zip("xyz", doc["soft_iron"])]
        lines += [""]
    if doc.get("bias") is not None:
        lines += ["| axis | bias [sensor units] | scale [sensor units / nT] |", "|---|---|---|"]
        lines += [f"| {a} | {_fmt(b, 6)} | {_fmt(s, 6)} |" for a, b, s in zip("xyz", doc["bias"], doc["scale"])]
        lines += ["", "| swing term | A | B | C | D | E |", "|---|---|---|---|---|---|",
                  "| [rad] | " + " | ".join(_fmt((doc.get("swing_rad") or {}).get(k), 5) for k in "ABCDE") + " |", ""]
    rows = [(k, v) for k, v in quality.items() if k not in ("gates", "excitation") and not isinstance(v, (dict, list))]
    if "excitation" in quality:
        rows.insert(1, ("excitation x/y/z", "/".join(_fmt(v, 3) for v in quality["excitation"].values())))
    if rows:
        lines += ["| quality | value |", "|---|---|"] + [f"| {k} | {_fmt(v)} |" for k, v in rows] + [""]
    gates = upgrade_gates(quality.get("gates"))
    if gates:
        lines += ["| gate | passed | code | reason |", "|---|---|---|---|"]
        lines += [f"| {g.get('name')} | {_fmt(g.get('passed'))} | {g.get('code')} | {_fmt(g.get('message'))} |"
                  for g in gates]
    return "\n".join(lines) + "\n"


def passes_table(passes: list[dict]) -> list[dict]:
    """One row per back-stepping pass: coefficients, leg-mean errors and the step [nT]."""
    rows = []
    for i, p in enumerate(passes):
        rows.append({"pass": p.get("index", i), "step_nT": p.get("step_nT"),
                     "horizontal_error_nT": p.get("horizontal_error_nT"), "vertical_error_nT": p.get("vertical_error_nT"),
                     "total_error_nT": p.get("total_error_nT"),
                     **{f"b{a}": v for a, v in zip("xyz", p.get("bias") or [])},
                     **{f"s{a}": v for a, v in zip("xyz", p.get("scale") or [])}})
    return rows


def publish_run_artifacts(outcome: dict) -> None:
    """Create a calibration's artifacts (inside a flow run): ``outcome`` is
    :meth:`fleet.calibration_run.CalibrationOutcome.to_dict`'s."""
    vehicle_id = outcome["vehicle_id"]
    create_markdown_artifact(key=artifact_key("calibration", vehicle_id), markdown=calibration_markdown(outcome),
                             description=f"Calibration of {vehicle_id}: coefficients and quality")
    run_id = outcome.get("run_id")
    if not run_id or outcome.get("reused"):
        return
    passes = outcome.get("passes") or []
    if passes:
        create_table_artifact(key=artifact_key("backstep", vehicle_id), table=passes_table(passes),
                              description=f"Back-stepping passes of run {run_id}")


def drift_markdown(check: dict) -> str:
    m = check.get("metrics") or {}
    lines = [f"# Drift check of {check['vehicle_id']} on mission {check['trial_id']}: "
             f"**{'FLAGGED' if check['flagged'] else 'ok'}**", "",
             f"Coefficients: version {check.get('version')}", "", "| metric | value |", "|---|---|"]
    for k in ("heading_rms_deg", "heading_max_deg", "n_heading_samples", "total_mean_error_nT", "total_rms_error_nT",
              "horizontal_mean_error_nT", "vertical_mean_error_nT"):
        lines.append(f"| {k} | {_fmt(m.get(k))} |")
    if check.get("reasons"):
        lines += ["", "Reasons:", ""] + [f"- `{r['code']}` {r['message']}" for r in check["reasons"]]
    return "\n".join(lines) + "\n"
