"""``magcal demo``: a small simulated fleet through every flow, end to end.

Three vehicles from :mod:`calibration.simulate` — AUV-01 (the paper's axis-aligned truth),
AUV-02 (a fleet sibling with other bias and scale), AUV-03 (a level, yaw-only spin test that
leaves the z axis unexcited: its calibration is refused) — write their logs into an inbox under
the home, and the inbox watcher ingests and processes them through Prefect (ingest_trial →
process_trial → calibrate). Then one mission per calibrated vehicle lands: AUV-01's
on the same sensor (the drift check passes), AUV-02's after its sensor changed (flagged).
Reports are written under ``<home>/reports/``.

May import: calibration, storage, fleet, pipelines, reports, the standard library (never services: its reports come through fleet.report_pages).
"""

from __future__ import annotations

from pathlib import Path

from calibration.simulate import (TrialSettings, axis_aligned_truth, simulate_fleet_vehicle, simulate_mission,
                                  simulate_spin_test, vary_truth, write_trial_csv)
from pipelines.inbox import InboxWatcher, candidates
from fleet.report_pages import (fleet_report_html_from_store, history_report_html_from_store,
                                    run_report_html_from_store)
from reports import write_report
from storage.store import Store

#: What the demo stages on purpose, told before it runs and in its summary.
STAGED = ("AUV-03's spin test is yaw-only (level, no roll or pitch): its calibration is REJECTED on purpose, "
          "and it is served nothing",
          "AUV-02's sensor changes after its calibration: the drift check of its mission is FLAGGED on purpose")


def _write(inbox: Path, vehicle_id: str, kind: str, trial, name: str) -> Path:
    folder = inbox / vehicle_id / kind
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.csv"
    part = path.with_name(path.name + ".part")  # written under a .part name, renamed in: landed at once
    write_trial_csv(part, trial)
    part.replace(path)
    return path


def simulate_inbox(inbox: Path, *, rate_hz: float = 10.0) -> dict:
    """Write the demo fleet's calibration logs into ``inbox``; return the truths by vehicle."""
    truths = {"AUV-01": axis_aligned_truth(vehicle_id="AUV-01"),
              "AUV-02": vary_truth(axis_aligned_truth(), 7, vehicle_id="AUV-02"),
              "AUV-03": vary_truth(axis_aligned_truth(), 11, vehicle_id="AUV-03")}
    ends = {}
    for seed, (vehicle_id, truth) in enumerate(truths.items(), start=1):
        sims = simulate_fleet_vehicle(vehicle_id, truth=truth, seed=seed, rate_hz=rate_hz)
        spin = sims.calibration
        if vehicle_id == "AUV-03":
            spin = simulate_spin_test(truth, TrialSettings(seed=seed, rate_hz=rate_hz), yaw_only=True,
                                      t0_s=float(sims.calibration.trial.time_s[0]))
        _write(inbox, vehicle_id, "calibration", spin.trial, f"{vehicle_id}-spin")
        _write(inbox, vehicle_id, "out_and_back", sims.out_and_back.trial, f"{vehicle_id}-out-and-back")
        _write(inbox, vehicle_id, "validation", sims.validation.trial, f"{vehicle_id}-validation")
        ends[vehicle_id] = float(sims.validation.trial.time_s[-1])
    return {"truths": truths, "ends": ends}


def simulate_missions(inbox: Path, truths: dict, ends: dict, *, rate_hz: float = 10.0) -> None:
    """AUV-01 on its own sensor; AUV-02 after a sensor change (its coefficients are now wrong)."""
    plan = {"AUV-01": truths["AUV-01"], "AUV-02": vary_truth(truths["AUV-02"], 99, bias_sd=600.0, scale_rel_sd=0.08)}
    for seed, (vehicle_id, truth) in enumerate(plan.items(), start=21):
        mission = simulate_mission(truth, TrialSettings(seed=seed, rate_hz=rate_hz), n_lanes=4, lane_length_m=900.0,
                                   dive_s=300.0, surface_s=60.0, t0_s=ends[vehicle_id] + 86400.0)
        _write(inbox, vehicle_id, "mission", mission.trial, f"{vehicle_id}-mission-1")


def write_reports(home: Path, store) -> list[str]:
    """Run, history and fleet reports under <home>/reports/; the paths written."""
    paths = []
    runs, _ = store.runs.list(limit=100)
    for run in runs:
        if run["status"] == "running":
            continue
        paths.append(str(write_report(run_report_html_from_store(store, run["run_id"]),
                                      home / "reports" / f"run-{run['vehicle_id']}-{run['run_id']}.html")))
    paths.append(str(write_report(fleet_report_html_from_store(store), home / "reports" / "fleet.html")))
    for v in store.list_vehicles():
        vid = v["vehicle_id"]
        paths.append(str(write_report(history_report_html_from_store(store, vid),
                                      home / "reports" / f"history-{vid}.html")))
    return paths


def run_demo(home, *, progress=None, rate_hz: float = 10.0) -> dict:
    """Simulate, process through the flows, report; return the summary."""

    progress = progress or (lambda message: None)
    home = Path(home)
    store = Store.open(home)
    inbox = home / "inbox"
    for line in STAGED:
        progress(f"staged on purpose: {line}")
    progress(f"simulating 3 vehicles' calibration logs into {inbox}")
    sim = simulate_inbox(inbox, rate_hz=rate_hz)
    watcher = InboxWatcher(inbox, str(store.home), interval_s=0.0, echo=progress)
    progress("processing the inbox through Prefect (ingest_trial → process_trial → calibrate)")
    handled = watcher.process_batch([p for p in _landed(inbox)])
    progress("simulating missions (AUV-02's sensor has changed since its calibration)")
    simulate_missions(inbox, sim["truths"], sim["ends"], rate_hz=rate_hz)
    handled += watcher.process_batch([p for p in _landed(inbox)])
    progress("writing reports")
    reports = write_reports(store.home, store)
    return summarise(store, inbox, handled, reports)


def _landed(inbox: Path):
    return candidates(inbox)


def summarise(store, inbox: Path, handled: list[dict], reports: list[str]) -> dict:
    vehicles, rejected = {}, []
    for v in store.list_vehicles():
        vid = v["vehicle_id"]
        versions = store.versions.list(vid)
        current = store.versions.latest_published(vid)  # the demo's vehicles have one sensor each
        vehicles[vid] = {"published_version": None if current is None else current["version"],
                         "versions": [{"version": x["version"], "status": x["status"], "run_id": x["run_id"],
                                       "reasons": x["reasons"]} for x in versions]}
        rejected += [{"vehicle_id": vid, "version": x["version"], "run_id": x["run_id"], "reasons": x["reasons"]}
                     for x in versions if x["status"] == "rejected"]
    drift, _ = store.drift.list(limit=100)
    return {"home": str(store.home), "inbox": str(inbox),
            "files": [{k: r.get(k) for k in ("source", "status", "trial_id", "error")} for r in handled],
            "vehicles": vehicles, "rejected": rejected,
            "drift_checks": [{k: d[k] for k in ("vehicle_id", "trial_id", "version", "flagged", "reasons")} for d in drift],
            "published_documents": sorted(str(p) for p in (store.home / "published").glob("*.json")),
            "reports": reports,
            "next": ["magcal --help", f"magcal fleet --home {store.home}",
                     f"magcal history --vehicle AUV-03 --home {store.home}",
                     f"magcal serve --home {store.home}",
                     f"magcal token create --role vehicle --vehicle AUV-01 --home {store.home}",
                     "curl -H 'Authorization: Bearer <secret>' "
                     "http://127.0.0.1:8000/v1/vehicles/AUV-01/coefficients/latest"]}


def summary_text(s: dict) -> str:
    lines = [f"Demo store: {s['home']}", f"Inbox: {s['inbox']} (processed/ and failed/ folders beside each log)", "",
             "Staged on purpose (the demo's point, not a fault):"] + [f"  - {line}" for line in STAGED] + ["",
             "Versions:"]
    for vid, v in s["vehicles"].items():
        listed = ", ".join(f"v{x['version']} {x['status']}" for x in v["versions"]) or "none"
        lines.append(f"  {vid}: {listed}; served: {('v' + str(v['published_version'])) if v['published_version'] else 'nothing'}")
    lines += ["", "Rejected:"]
    for r in s["rejected"] or []:
        lines.append(f"  {r['vehicle_id']} v{r['version']} (run {r['run_id']}):")
        lines += [f"    - {reason['message']}" for reason in r["reasons"] or []]
    if not s["rejected"]:
        lines.append("  none")
    lines += ["", "Drift checks:"]
    for d in s["drift_checks"]:
        lines.append(f"  {d['vehicle_id']} mission {d['trial_id']} with v{d['version']}: "
                     + ("FLAGGED — " + "; ".join(r["message"] for r in d["reasons"]) if d["flagged"] else "ok"))
    lines += ["", "Published documents:"] + [f"  {p}" for p in s["published_documents"]]
    lines += ["", "Reports:"] + ([f"  {p}" for p in s["reports"]] or ["  (the reports package is not installed)"])
    lines += ["", "Next:"] + [f"  {c}" for c in s["next"]]
    return "\n".join(lines)
