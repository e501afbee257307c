"""``magcal simulate``: a complete sample set of one vehicle from a :mod:`calibration.simulate`
scenario, to try magcal on: the CSVs of a spin test, an out-and-back, a validation survey and a
mission, the validation survey also as an ArduPilot DataFlash log, the true headings, and
``truth.json`` (the true sensor errors). The README's user's day runs on it as written.

May import: numpy, calibration.simulate, storage.dataflash_writer, services.cli (exits, parser's
scenario names), the standard library.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from calibration.simulate import (_PRESETS, PRESET_RUN_OPTIONS, simulate_fleet_vehicle, simulate_mission,
                                  write_trial_csv)
from services.cli.exits import EXIT_OK
from services.cli.parser import SCENARIOS
from storage.dataflash_writer import write_dataflash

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


def sample_truth(scenario: str, vehicle_id: str):
    """The scenario's vehicle, its sensor in mG (mean sensitivity :data:`MG_PER_NT`), and its
    trial settings. The scenario's scale anisotropy, bias (in proportion), soft iron,
    misalignment and under-way field are kept."""
    make_truth, make_settings = _PRESETS[SCENARIOS[scenario]]
    truth = make_truth()
    k = MG_PER_NT / float(np.mean(truth.scale))
    truth = replace(truth, vehicle_id=vehicle_id, units="mG", scale=tuple(np.asarray(truth.scale) * k),
                    bias=tuple(np.asarray(truth.bias) * k), noise_sensor_units=tuple(
                        np.asarray(truth.noise_sensor_units) * k))
    return truth, make_settings


def simulate_sample_set(scenario: str, *, vehicle_id: str = "AUV-01", seed: int = 1, rate_hz: float = 10.0):
    """The simulated trials of a sample set: (truth, VehicleTrials, mission SimulatedTrial)."""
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


__all__ = ["cmd_simulate", "write_sample_set", "simulate_sample_set", "sample_truth", "SAMPLE_FILES"]
