"""``magcal publish``, ``rollback``, ``trials``, ``runs`` and ``simulate``: the fleet engineer's
remaining commands (issue 15 item 9).

- ``publish`` / ``rollback`` call the same store methods as the API's publish and roll-back
  routes (:meth:`storage.repositories.versions.VersionRepository.publish`, :meth:`~storage.repositories.versions.VersionRepository.rollback`), so they are
  audited the same way: one transaction, the actor (here ``<user>@<host> (cli)``) and the reason
  in the audit log, the published document file rewritten (a running API serves it at once).
- ``trials`` / ``runs`` list the catalog, newest first, as a table or ``--json``.
- ``simulate`` writes a complete sample set of one vehicle from a :mod:`calibration.simulate`
  scenario: the CSVs of a spin test, an out-and-back, a validation survey and a mission, the
  validation survey also as an ArduPilot DataFlash log, and ``truth.json`` (the true sensor
  errors). The README's user's day runs on it as written.

May import: storage, calibration, services.cli (its output helpers), the standard library.
"""

from __future__ import annotations

import difflib
import getpass
import json
import socket
from dataclasses import replace
from pathlib import Path

from services.cli import EXIT_OK, _store, _table

#: Scenario name → ``calibration.simulate`` preset.
SCENARIOS = {"axis-aligned": "axis_aligned", "steel-hull": "steel_hull", "surface": "surface"}

#: Files of a sample set: name → (trial kind, what it is).
SAMPLE_FILES = {
    "spin.csv": ("calibration", "spin test on the spot (docs/method.md §4): sphere fit"),
    "run.csv": ("out_and_back", "out-and-back run with its surface swing (docs/method.md §6-7): back-stepping, swing fit"),
    "survey.BIN": ("validation", "validation survey as an ArduPilot DataFlash log (same data as survey.csv)"),
    "survey.csv": ("validation", "validation survey (docs/method.md §8), as CSV"),
    "mission.csv": ("mission", "a lawnmower mission a day later: drift check, apply"),
}

#: Nominal sensitivity of a magnetometer logging milligauss [mG nT⁻¹] (1 mG = 100 nT).
MG_PER_NT = 0.01


def cli_actor() -> str:
    """The audit log's actor for a command run here: ``<user>@<host> (cli)``."""
    try:
        user = getpass.getuser()
    except (KeyError, OSError):  # no passwd entry and no LOGNAME/USER (containers)
        user = "unknown"
    return f"{user}@{socket.gethostname()} (cli)"


def known_vehicle(store, vehicle_id: str) -> str:
    """``vehicle_id`` if the store knows it, else NotFoundError naming the store and a near miss."""
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.errors import NotFoundError
    from storage.paths import check_vehicle_id
    check_vehicle_id(vehicle_id)
    known = [v["vehicle_id"] for v in store.list_vehicles()]
    if vehicle_id in known:
        return vehicle_id
    near = [k for k in known if k.lower() == vehicle_id.lower()] or difflib.get_close_matches(vehicle_id, known, 1)
    hint = f" (did you mean {near[0]}?)" if near else ""
    raise NotFoundError(f"no vehicle {vehicle_id} in the store at {store.home}{hint}")


# --------------------------------------------------------------------------------------------
# publish, rollback


def _status_line(doc: dict, action: str, previous: int | None, reason: str) -> str:
    was = f" (was v{previous})" if previous is not None else ""
    return f"{doc['vehicle_id']} version {doc['version']} is now published{was} — {action}, audited: {reason}"


def _published_version(store, vehicle_id: str, sensor_id: str | None = None) -> int | None:
    """The published version of the vehicle's sensor (of its one published sensor when None)."""
    doc = store.versions.latest_published(vehicle_id, sensor_id)
    return None if doc is None else int(doc["version"])


def _sensor_of_version(store, vehicle_id: str, version: int) -> str:
    from storage.sensors import document_sensor_id  # storage loads in ~1.5 s: not for --help or config
    return document_sensor_id(store.versions.get(vehicle_id, version))


def cmd_publish(args, out) -> int:
    store = _store(args)
    vehicle_id = known_vehicle(store, args.vehicle)
    previous = _published_version(store, vehicle_id, _sensor_of_version(store, vehicle_id, args.version))
    doc = store.versions.publish(vehicle_id, args.version, actor=cli_actor(), reason=args.reason)
    out.result(doc, _status_line(doc, "publish_reviewed", previous, args.reason.strip()))
    return EXIT_OK


def cmd_reject(args, out) -> int:
    store = _store(args)
    vehicle_id = known_vehicle(store, args.vehicle)
    doc = store.versions.reject(vehicle_id, args.version, actor=cli_actor(), reason=args.reason)
    published = _published_version(store, vehicle_id, _sensor_of_version(store, vehicle_id, args.version))
    kept = f"v{published} stays published" if published is not None else "nothing is published"
    out.result(doc, f"{vehicle_id} version {doc['version']} is now rejected ({kept}) — reject, audited: "
                    f"{args.reason.strip()}")
    return EXIT_OK


def rollback_target(store, vehicle_id: str, sensor_id: str | None = None) -> int:
    """The version a plain roll-back returns to: the newest superseded version of the sensor
    (the vehicle's one published sensor when None) older than its published one (the one
    published before it). LookupError when there is none."""
    current = _published_version(store, vehicle_id, sensor_id)
    if sensor_id is None and current is not None:
        sensor_id = _sensor_of_version(store, vehicle_id, current)
    superseded = [v["version"] for v in store.versions.list(vehicle_id, sensor_id=sensor_id)
                  if v["status"] == "superseded" and (current is None or v["version"] < current)]
    if not superseded:
        raise LookupError(f"vehicle {vehicle_id} has no earlier published version to roll back to"
                          + (f" (v{current} is published)" if current is not None else ""))
    return max(superseded)


def cmd_rollback(args, out) -> int:
    store = _store(args)
    vehicle_id = known_vehicle(store, args.vehicle)
    sensor = args.sensor if args.to_version is None else _sensor_of_version(store, vehicle_id, args.to_version)
    previous = _published_version(store, vehicle_id, sensor)
    target = args.to_version if args.to_version is not None else rollback_target(store, vehicle_id, sensor)
    doc = store.versions.rollback(vehicle_id, target, actor=cli_actor(), reason=args.reason)
    # what the store audited: a move forward, past the published version, is a publish (issue 27)
    action = store.versions.audit_log(vehicle_id)[-1]["action"]
    out.result(doc, _status_line(doc, action, previous, args.reason.strip()))
    return EXIT_OK


# --------------------------------------------------------------------------------------------
# trials, runs


def _footer(shown: int, total: int) -> str:
    return "" if shown >= total else f"\n(showing the newest {shown} of {total}; --limit N for more)"


def cmd_trials(args, out) -> int:
    store = _store(args)
    vehicle_id = None if args.vehicle is None else known_vehicle(store, args.vehicle)
    records, total = store.trials.list(vehicle_id, kind=args.kind, since=args.since, until=args.until,
                                       limit=args.limit)
    rows = [r.to_dict() for r in records]
    if args.ids:
        out.result(None, "\n".join(r["trial_id"] for r in rows))
        return EXIT_OK
    if args.json:
        out.result({"data": rows, "count": total})
        return EXIT_OK
    out.result(None, _table(rows, ["trial_id", "vehicle_id", "kind", "start_time", "n_rows", "units",
                                   "source_name"]) + _footer(len(rows), total))
    return EXIT_OK


def _run_row(run: dict) -> dict:
    metrics = run.get("metrics") or {}
    validation = metrics.get("validation") if isinstance(metrics.get("validation"), dict) else {}
    rms = validation.get("heading_rms_deg", metrics.get("validation_heading_rms_deg"))
    return {"run_id": run["run_id"], "vehicle_id": run["vehicle_id"], "status": run["status"],
            "version": run["version"], "created_at": run["created_at"], "finished_at": run["finished_at"],
            "heading_rms_deg": None if rms is None else round(float(rms), 3),
            "error": run.get("error")}


def cmd_runs(args, out) -> int:
    store = _store(args)
    vehicle_id = None if args.vehicle is None else known_vehicle(store, args.vehicle)
    runs, total = store.runs.list(vehicle_id, since=args.since, until=args.until, status=args.status,
                                  limit=args.limit)
    if args.ids:
        out.result(None, "\n".join(r["run_id"] for r in runs))
        return EXIT_OK
    if args.json:
        out.result({"data": runs, "count": total})
        return EXIT_OK
    rows = [_run_row(r) for r in runs]
    out.result(None, _table(rows, ["run_id", "vehicle_id", "status", "version", "created_at", "heading_rms_deg",
                                   "error"]) + _footer(len(rows), total))
    return EXIT_OK


# --------------------------------------------------------------------------------------------
# simulate


def sample_truth(scenario: str, vehicle_id: str):
    """The scenario's vehicle, its sensor in mG (mean sensitivity :data:`MG_PER_NT`), and its
    trial settings. The scenario's scale anisotropy, bias (in proportion), soft iron,
    misalignment and under-way field are kept."""
    # numpy (~0.3 s): only simulate needs it, not --help
    import numpy as np

    # the numerics (numpy, scipy.optimize, ~1 s): not for --help, config or vehicle-sync
    from calibration.simulate import _PRESETS
    make_truth, make_settings = _PRESETS[SCENARIOS[scenario]]
    truth = make_truth()
    k = MG_PER_NT / float(np.mean(truth.scale))
    truth = replace(truth, vehicle_id=vehicle_id, units="mG", scale=tuple(np.asarray(truth.scale) * k),
                    bias=tuple(np.asarray(truth.bias) * k), noise_sensor_units=tuple(
                        np.asarray(truth.noise_sensor_units) * k))
    return truth, make_settings


def simulate_sample_set(scenario: str, *, vehicle_id: str = "AUV-01", seed: int = 1, rate_hz: float = 10.0):
    """The simulated trials of a sample set: (truth, VehicleTrials, mission SimulatedTrial)."""
    # the numerics (numpy, scipy.optimize, ~1 s): not for --help, config or vehicle-sync
    from calibration.simulate import PRESET_RUN_OPTIONS, simulate_fleet_vehicle, simulate_mission

    if scenario not in SCENARIOS:
        raise ValueError(f"scenario must be one of {', '.join(SCENARIOS)}, got {scenario!r}")
    truth, make_settings = sample_truth(scenario, vehicle_id)
    settings = make_settings(seed, rate_hz)
    preset = SCENARIOS[scenario]
    sims = simulate_fleet_vehicle(vehicle_id, preset=preset, truth=truth, settings=settings, seed=seed,
                                  rate_hz=rate_hz)
    mission = simulate_mission(truth, replace(settings, seed=seed + 100), **{
        "n_lanes": 4, "lane_length_m": 900.0, "dive_s": 300.0, "surface_s": 60.0,
        "t0_s": float(sims.validation.trial.time_s[-1]) + 86400.0,
        **PRESET_RUN_OPTIONS.get(preset, {}).get("mission", {})})
    return truth, sims, mission


def write_sample_set(folder: Path, scenario: str, *, vehicle_id: str = "AUV-01", seed: int = 1,
                     rate_hz: float = 10.0) -> dict:
    """Write :data:`SAMPLE_FILES` and ``truth.json`` into ``folder``; return the manifest."""
    # numpy (~0.3 s): only simulate needs it, not --help
    import numpy as np

    # the numerics (numpy, scipy.optimize, ~1 s): not for --help, config or vehicle-sync
    from calibration.simulate import write_trial_csv
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.dataflash_writer import write_dataflash

    truth, sims, mission = simulate_sample_set(scenario, vehicle_id=vehicle_id, seed=seed, rate_hz=rate_hz)
    folder.mkdir(parents=True, exist_ok=True)
    trials = {"spin.csv": sims.calibration.trial, "run.csv": sims.out_and_back.trial,
              "survey.csv": sims.validation.trial, "mission.csv": mission.trial}
    for name, trial in trials.items():
        part = folder / f".{name}.part"
        write_trial_csv(part, trial)
        part.replace(folder / name)
    # The vehicle's own (older) onboard calibration removed most of the bias: ArduPilot adds
    # its offsets, so they are the negative of the bias it estimated.
    onboard = np.round(-0.9 * np.asarray(truth.bias))
    write_dataflash(folder / "survey.BIN", sims.validation.trial, onboard_offsets_mG=onboard)
    files = {name: {"kind": kind, "what": what, "rows": (trials.get(name) or sims.validation.trial).n_samples,
                    "bytes": (folder / name).stat().st_size} for name, (kind, what) in SAMPLE_FILES.items()}
    manifest = {
        "scenario": scenario, "vehicle_id": vehicle_id, "seed": seed, "rate_hz": rate_hz, "units": "mG",
        "files": files,
        "truth": {"bias_mG": list(truth.bias), "scale_mG_per_nT": list(truth.scale),
                  "soft_iron": [list(r) for r in truth.soft_iron], "misalignment_deg": list(truth.misalignment_deg),
                  "underway_field_nT": list(truth.underway_field_nT),
                  "noise_mG": list(truth.noise_sensor_units)},
        "onboard_offsets_mG": onboard.tolist(),
    }
    # The true headings, to check what `magcal apply` writes against (issue 24: the README's day).
    for name, sim in truth_heading_files(sims, mission).items():
        np.savetxt(folder / name, np.column_stack([sim.trial.time_s, sim.true_heading_deg]), fmt="%.6f",
                   delimiter=",", header="time,true_heading_deg", comments="")
    manifest["true_headings"] = list(truth_heading_files(sims, mission))
    (folder / "truth.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def truth_heading_files(sims, mission) -> dict:
    """The simulated trials whose true heading [deg] a sample set carries, by file name."""
    return {"mission-truth.csv": mission, "survey-truth.csv": sims.validation}


def cmd_simulate(args, out) -> int:
    folder = Path(args.output)
    out.progress(f"simulating the {args.scenario} scenario for {args.vehicle} into {folder}")
    manifest = write_sample_set(folder, args.scenario, vehicle_id=args.vehicle, seed=args.seed, rate_hz=args.rate_hz)
    lines = [f"wrote a sample set of {args.vehicle} ({args.scenario}, sensor in mG) to {folder}:"]
    lines += [f"  {name:<12} {f['kind']:<13} {f['rows']:>6} rows  {f['what']}" for name, f in manifest["files"].items()]
    lines += ["  truth.json   the true sensor errors, to compare with the calibration", "", "next:",
              f"  magcal ingest {folder / 'spin.csv'} --vehicle {args.vehicle} --kind calibration --units mG"]
    out.result(dict(manifest, folder=str(folder.absolute())), "\n".join(lines))
    return EXIT_OK


# --------------------------------------------------------------------------------------------
# Registration


def register(add) -> None:
    """Add the commands to ``magcal``'s parser; ``add(name, func, help)`` is build_parser's."""
    p = add("publish", cmd_publish, "publish a reviewed candidate or rejected version (audited, like the API's publish)")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--version", type=int, required=True, help="the candidate or rejected version to publish after review")
    p.add_argument("--reason", required=True, help="why it may be published despite its gates (kept in the audit log)")

    p = add("reject", cmd_reject, "reject a candidate version (audited, like the API's reject); the published "
            "one stays")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--version", type=int, required=True, help="the candidate version to reject")
    p.add_argument("--reason", required=True, help="why (kept in the audit log)")

    p = add("rollback", cmd_rollback, "make the version published before the current one published again "
            "(audited, like the API's rollback)")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--reason", required=True, help="why (kept in the audit log)")
    p.add_argument("--to-version", type=int, help="roll back to this superseded version instead "
                   "(default: the newest one older than the published version)")
    p.add_argument("--sensor", metavar="ID", help="the magnetometer whose published version is rolled back (a "
                   "vehicle with several; --to-version names it already)")

    p = add("trials", cmd_trials, "list the stored trials, newest first")
    p.add_argument("--vehicle", help="only this vehicle's trials")
    p.add_argument("--kind", choices=("calibration", "out_and_back", "validation", "mission"),
                   help="only trials of this kind")
    p.add_argument("--since", help="only trials starting at or after this time (ISO-8601 UTC, e.g. 2026-01-31 or "
                   "2026-01-31T12:00:00Z)")
    p.add_argument("--until", help="only trials starting at or before this time (ISO-8601 UTC, e.g. 2026-01-31 "
                   "or 2026-01-31T12:00:00Z)")
    p.add_argument("--limit", type=int, default=50)
    p.add_argument("--ids", action="store_true", help="print only the ids, newest first, one a line (for scripts: "
                   "magcal report \"$(magcal runs --vehicle AUV-01 --limit 1 --ids)\" -o run.html)")

    p = add("runs", cmd_runs, "list the calibration runs, newest first")
    p.add_argument("--vehicle", help="only this vehicle's runs")
    p.add_argument("--status", choices=("running", "succeeded", "rejected", "failed"),
                   help="only runs that ended so (or are still running)")
    p.add_argument("--since", help="only runs started at or after this time (ISO-8601 UTC, e.g. 2026-01-31 or "
                   "2026-01-31T12:00:00Z)")
    p.add_argument("--until", help="only runs started at or before this time (ISO-8601 UTC, e.g. 2026-01-31 or "
                   "2026-01-31T12:00:00Z)")
    p.add_argument("--limit", type=int, default=50)
    p.add_argument("--ids", action="store_true", help="print only the ids, newest first, one a line (for scripts: "
                   "magcal report \"$(magcal runs --vehicle AUV-01 --limit 1 --ids)\" -o run.html)")

    p = add("simulate", cmd_simulate, "write a sample set of one vehicle's logs (spin test, out-and-back, "
            "validation as CSV and ArduPilot .BIN, mission) to try magcal on")
    p.add_argument("--scenario", default="axis-aligned", choices=tuple(SCENARIOS),
                   help="axis-aligned: the paper's sensor errors, still water; steel-hull: soft iron, "
                   "misalignment, an under-way field, AHRS bias and a current; surface: a surface vessel with "
                   "GPS throughout, never diving (default axis-aligned)")
    p.add_argument("-o", "--output", required=True, help="folder to write the files into (created)")
    p.add_argument("--vehicle", default="AUV-01", help="vehicle id written into the logs (default AUV-01)")
    p.add_argument("--seed", type=int, default=1, help="seed of every random draw: the same seed, the same files "
                   "(default 1)")
    p.add_argument("--rate-hz", type=float, default=10.0, help="sample rate of the logs [Hz] (default 10)")


__all__ = ["register", "write_sample_set", "simulate_sample_set", "rollback_target", "cli_actor", "known_vehicle", "SCENARIOS"]
