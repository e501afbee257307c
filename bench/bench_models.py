"""Benchmark: the paper's method, the full model and magyc's calibrators on the same trials (issue 8).

Simulated vehicles (calibration.simulate.simulate_fleet_vehicle, 10 Hz): ``axis_aligned``
(the paper's own model holds, still water), ``axis_aligned_current`` (the same with a
0.05 m/s current) and ``steel_hull`` (soft-iron cross-coupling, mounting misalignment, an
under-way field, AHRS bias, a 0.08 m/s current, a pier anomaly). Rows:

- paper: calibration.method.calibrate (sphere fit → back-stepping → swing);
- full: calibration.full.full_fit, then its swing (current-corrected course, estimated delay);
- magyc TWOSTEP / sphere / ellipsoid: MBARI/CoMPAS ``magyc`` fitted on the same two trials as
  the paper's and the full model's fits — the spin test's and the out-and-back run's readings
  together (these three methods take any set of magnetometer readings; the steel hull's
  under-way bias is only in the run) — each followed by the paper's swing step
  (calibration.swing.swing_fit_trial on the out-and-back's GPS course, delay 2 s — what
  calibration.method does after its own fit). Every row thus sees the spin test and the run.

Two views of the same fits, because the swing step's reference decides the current case:

- ``same reference``: every calibrator's swing fitted against the one course — the
  out-and-back's GPS course corrected for the water current the full fit estimated
  (calibration.full.current_corrected_course), the reference the full model's swing uses. The
  rows then differ by their calibration only.
- ``as a user gets it``: what each system does on its own — the paper's method and the magyc
  rows swing against the raw GPS course (a current then shows as a false deviation), the full
  model against its corrected course.

Then the thruster-current scenario of issue 16, with its own rows (bench/models_thruster.py).

Columns, on the separate validation trial's under-way samples, against the simulator's truth:
heading RMS and max error vs the TRUE heading [deg], and the RMS of |H_cal − H_true| [nT].
"Beats all" compares the full model with every other row; when magyc's rows could not be run
it is not determined (compared with the paper's row alone it would claim more than was measured).

magyc pins numpy < 2, so it runs in its own virtual environment under bench/out/ (ignored by
git), created on first use with ``python -m venv`` and ``pip install magyc``; the spin test is
exported to .npz and bench/magyc_runner.py runs there. If it cannot be installed, those rows
print the reason instead of numbers.

    python -m bench models
    python -m bench.bench_models [--quick] [--no-magyc]

``--quick`` (the smoke run) uses magyc only when its virtual environment is already there (it
never installs it: that takes minutes).
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

OUT = pathlib.Path(__file__).parent / "out"
VENV = OUT / "magyc-venv"
RUNNER = pathlib.Path(__file__).parent / "magyc_runner.py"
CASES = ("axis_aligned", "axis_aligned_current", "steel_hull")
#: The environment of each case: the axis-aligned truth once in still water and once with the
#: issue's 0.05 m/s current (a current biases course against heading, which the paper's swing
#: terms learn as a false deviation); the steel hull with its harsher preset environment.
CURRENT_CASE = {"current_speed_mps": 0.05, "current_direction_deg": 30.0}
ROWS = ("paper", "full", "magyc TWOSTEP", "magyc sphere", "magyc ellipsoid")
#: The two views of every case (see the module docstring).
SAME_REFERENCE, AS_USER_GETS_IT = "same reference", "as a user gets it"
VIEWS = (SAME_REFERENCE, AS_USER_GETS_IT)
#: The magyc methods need a gyroscope for these; the trial logs have none.
MAGYC_NOT_RUN = {"magyc_bfg / magyc_ifg / magyc_ls / magyc_nls": "need the gyroscope angular rate and its time "
                 "base (docs/trial-log.md logs carry none); TWOSTEP, sphere and ellipsoid fits need only the magnetometer"}


def _venv_python() -> pathlib.Path:
    return VENV / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def ensure_magyc(*, install: bool = True) -> tuple[pathlib.Path | None, str]:
    """magyc's venv python, creating it when missing (unless ``install`` is False); (None, reason)
    when it cannot be had."""
    py = _venv_python()
    if py.exists():
        ok = subprocess.run([str(py), "-c", "import magyc"], capture_output=True, text=True)
        if ok.returncode == 0:
            return py, "ok"
    if not install:
        return None, f"not installed in {VENV} (--quick does not install it; run the full benchmark once)"
    OUT.mkdir(parents=True, exist_ok=True)
    # magyc 1.0.0 needs Python < 4 and numpy < 2, scipy, jax < 0.5, gtsam 4.2, navlib: its own venv.
    base = sys.executable if sys.prefix == sys.base_prefix else os.path.join(sys.base_prefix, "bin", "python3")
    steps = ([base, "-m", "venv", str(VENV)], [str(py), "-m", "pip", "install", "-q", "magyc"])
    for cmd in steps:
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
        except (OSError, subprocess.TimeoutExpired) as e:
            return None, f"{' '.join(cmd[:3])} failed: {e}"
        if r.returncode != 0:
            tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or ["no output"]
            return None, f"{' '.join(cmd[:3])} failed: {tail[0]}"
    return py, "ok"


#: Printed above the tables: which trials each row's calibration saw.
TRIALS_HEADER = ("every row is fitted on the same trials: paper and full on the spin test and the out-and-back "
                 "run, magyc TWOSTEP / sphere / ellipsoid on the readings of both together, each then swung on "
                 "the out-and-back run; scored on the separate validation trial against the true heading")


def magyc_readings(spin_trial, out_and_back) -> np.ndarray:
    """What magyc's fits are given: the spin test's and the out-and-back run's raw readings [sensor units]."""
    return np.vstack([spin_trial.mag, out_and_back.mag])


def _scaled_spin(raw, ref_total_nT: float):
    """The readings (n, 3) scaled by one scalar to ~1 G, and that scalar [G per sensor unit]."""
    raw = np.asarray(raw, dtype=float)
    radius = float(np.median(np.linalg.norm(raw - raw.mean(axis=0), axis=1)))
    k = (ref_total_nT / 1e5) / radius
    return raw * k, k


def run_magyc(py, readings, reference, noise_nT: float) -> dict:
    """Run the runner in magyc's venv on ``readings`` (n, 3) [sensor units]; return its JSON
    (per-method results or errors)."""
    scaled, k = _scaled_spin(readings, reference.total_nT)
    with tempfile.TemporaryDirectory(dir=OUT) as tmp:
        src, dst = pathlib.Path(tmp) / "spin.npz", pathlib.Path(tmp) / "out.json"
        np.savez(src, mag=scaled, reference_G=reference.ned_nT / 1e5, noise_G=np.float64(noise_nT / 1e5))
        r = subprocess.run([str(py), str(RUNNER), str(src), str(dst)], capture_output=True, text=True, timeout=900)
        if r.returncode != 0:
            reason = (r.stderr.strip().splitlines() or ["no output"])[-1]
            return {m: {"error": f"runner failed: {reason}"} for m in ("twostep", "sphere", "ellipsoid")}
        out = json.loads(dst.read_text())
    out["scale_G_per_unit"] = k
    return out


def magyc_coefficients(result: dict, k: float, readings, ref_total_nT: float, *, method: str):
    """(W, b) in the project's convention ``H = W (raw − b)`` [nT per sensor unit, sensor units].

    magyc documents calibrated = inv(S) (k·raw − h) in the scaled units, and so it is for
    TWOSTEP. Its ``ellipsoid_fit`` however returns as S the transformation that maps the
    ellipsoid *onto* the sphere (evecs · diag(r/radii) · evecsᵀ): applied through inv(S) the
    axis-aligned spin test comes out 22 % out of round, applied directly 0.007 %. So the
    ellipsoid's S is applied directly, which is the reading that favours magyc. The sphere and
    ellipsoid fits normalise the radius, not to the field, so every W is scaled to make the
    median |H| of the fitted readings equal the IGRF at the site (the only reference they have).
    """
    h = np.asarray(result["hard_iron"], dtype=float)
    s = np.eye(3) if result["soft_iron"] is None else np.asarray(result["soft_iron"], dtype=float)
    w = (s if method == "ellipsoid" else np.linalg.inv(s)) * k
    b = h / k
    cal = (np.asarray(readings, dtype=float) - b) @ w.T
    w = w * (ref_total_nT / float(np.median(np.linalg.norm(cal, axis=1))))
    return w, b


def _swing_like_paper(out_and_back, coefficients):
    """The paper's swing step (calibration.method.run_swing_step) for any coefficients."""
    from calibration.frames import heading_mag_rad
    from calibration.method import CalibrationSettings
    from calibration.swing import swing_fit_trial

    st = CalibrationSettings()
    has = out_and_back.gps_valid & np.isfinite(out_and_back.gps_course_deg)
    psi = np.full(out_and_back.n_samples, np.nan)
    psi[has] = heading_mag_rad(coefficients.field_nT(out_and_back.mag[has]), np.radians(out_and_back.roll_deg[has]),
                               np.radians(out_and_back.pitch_deg[has]))
    fit = swing_fit_trial(out_and_back, psi, gps_delay_s=st.gps_delay_s, estimate_delay=st.estimate_gps_delay,
                          max_condition=st.swing_max_condition)
    return coefficients.with_swing(fit.terms, fit.gps_delay_s)


def score(validation_sim, coefficients) -> dict:
    """Heading RMS / max vs the true heading [deg] and field-vector RMS [nT], under way."""
    uw = validation_sim.underway
    t = validation_sim.trial
    psi = coefficients.heading_deg(t.mag[uw], t.roll_deg[uw], t.pitch_deg[uw])
    e = (psi - validation_sim.true_heading_deg[uw] + 180.0) % 360.0 - 180.0
    d = coefficients.field_nT(t.mag[uw]) - validation_sim.true_field_b_nT[uw]
    return {"heading_rms_deg": float(np.sqrt(np.mean(e ** 2))), "heading_max_deg": float(np.abs(e).max()),
            "field_rms_nT": float(np.sqrt(np.mean(np.sum(d ** 2, axis=1))))}


def run_case(case: str, *, seed: int, magyc_py, magyc_reason: str) -> dict:
    """One case: ``{view: {row: metrics or {"error": why}}}`` for both views (module docstring)."""
    from calibration.coefficients import FULL, CoefficientSet
    from calibration.full import current_corrected_course, full_fit
    from calibration.method import calibrate, run_swing_step
    from calibration.reference import reference_for_trial
    from calibration.simulate import simulate_fleet_vehicle

    if case == "axis_aligned_current":
        from calibration.simulate import TrialSettings
        v = simulate_fleet_vehicle(f"BENCH-{case}", preset="axis_aligned", settings=TrialSettings(**CURRENT_CASE),
                                   seed=seed)
    else:
        v = simulate_fleet_vehicle(f"BENCH-{case}", preset=case, seed=seed)
    spin, oab, val = v.calibration.trial, v.out_and_back.trial, v.validation.trial
    same, user = {}, {}
    t = time.perf_counter()
    fit = full_fit(spin, oab)
    full_row = {**score(v.validation, fit.coefficients()), "fit_s": time.perf_counter() - t,
                "gps_delay_s": fit.gps_delay_s, "current_mps": [fit.current_north_mps, fit.current_east_mps]}
    same["full"] = user["full"] = full_row
    # The one reference of the "same reference" view: the course corrected for the full fit's current.
    corrected = current_corrected_course(oab, fit.current_north_mps, fit.current_east_mps)
    t = time.perf_counter()
    paper = calibrate(spin, oab, val)
    user["paper"] = {**score(v.validation, paper.coefficients), "fit_s": time.perf_counter() - t}
    bias, scale = paper.backstep.result.bias, paper.backstep.result.scale
    swing = run_swing_step(corrected, bias, scale)
    same["paper"] = {**score(v.validation, paper.coefficients.with_swing(swing.terms, swing.gps_delay_s)),
                     "fit_s": user["paper"]["fit_s"]}
    ref = reference_for_trial(spin)
    if magyc_py is None:
        for name in ROWS[2:]:
            same[name] = user[name] = {"error": magyc_reason}
        return {SAME_REFERENCE: same, AS_USER_GETS_IT: user}
    noise_nT = next(b.sigma for b in fit.blocks if b.name == "spin_total")
    readings = magyc_readings(spin, oab)
    res = run_magyc(magyc_py, readings, ref, noise_nT)
    for name, key in zip(ROWS[2:], ("twostep", "sphere", "ellipsoid")):
        r = res.get(key, {"error": "not run"})
        if "error" in r:
            same[name] = user[name] = {"error": r["error"]}
            continue
        w, b = magyc_coefficients(r, res["scale_G_per_unit"], readings, ref.total_nT, method=key)
        co = CoefficientSet(tuple(b), tuple(np.diag(np.linalg.inv(w))), model=FULL,
                            soft_iron=tuple(map(tuple, w)))
        for rows, course in ((user, oab), (same, corrected)):
            try:
                swung = _swing_like_paper(course, co)
            except Exception as e:  # the swing may refuse what the fit gives; say so
                rows[name] = {"error": f"swing fit failed: {type(e).__name__}: {e}"}
                continue
            rows[name] = {**score(v.validation, swung), "fit_s": r["seconds"]}
    return {SAME_REFERENCE: same, AS_USER_GETS_IT: user}


def verdict_of(rows: dict) -> dict:
    """The full model against the other rows of one view, on heading RMS.

    ``full_beats_all`` is True/False only when every other row has a number; when a row is
    missing (magyc not run) it is None and the outcome is against the rows that ran, named.
    Within 1 % of the best other row is a tie (the seeds' noise), not a win.
    """
    full = rows["full"]["heading_rms_deg"]
    ran = {k: r["heading_rms_deg"] for k, r in rows.items() if k != "full" and "heading_rms_deg" in r}
    missing = sorted(k for k, r in rows.items() if k != "full" and "heading_rms_deg" not in r)
    best_name = min(ran, key=ran.get)
    best_other = ran[best_name]
    outcome = "beats" if full < 0.99 * best_other else ("ties" if full <= 1.01 * best_other else "loses")
    return {"full_vs_best_other": outcome, "best_other": best_name, "compared_with": sorted(ran),
            "missing": missing, "full_beats_all": (outcome == "beats") if not missing else None,
            "factor_vs_paper": rows["paper"]["heading_rms_deg"] / full, "factor_vs_best_other": best_other / full}


def format_table(results: dict, view: str) -> str:
    lines = [f"{'case':<21} {'method':<16} {'hdg RMS [deg]':>13} {'hdg max [deg]':>13} {'|ΔH| RMS [nT]':>14}"]
    lines.append("-" * len(lines[0]))
    for case, views in results.items():
        rows = views[view]
        for name in ROWS:
            r = rows.get(name, {"error": "not run"})
            if "error" in r:
                lines.append(f"{case:<21} {name:<16} {'— ' + r['error']}")
            else:
                lines.append(f"{case:<21} {name:<16} {r['heading_rms_deg']:>13.4f} {r['heading_max_deg']:>13.3f} "
                             f"{r['field_rms_nT']:>14.1f}")
    return "\n".join(lines)


def format_verdict(verdict: dict) -> str:
    parts = []
    for case, v in verdict.items():
        text = (f"{case}: {v['full_vs_best_other']} {v['best_other']} (×{v['factor_vs_best_other']:.2f}; "
                f"×{v['factor_vs_paper']:.1f} vs paper)")
        if v["missing"]:
            text += f", beats all: not determined ({', '.join(v['missing'])} not run)"
        parts.append(text)
    return "; ".join(parts)


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    seed = 0
    if "--no-magyc" in argv:
        py, reason = None, "skipped (--no-magyc)"
    else:
        py, reason = ensure_magyc(install="--quick" not in argv)
    print(TRIALS_HEADER)
    results = {case: run_case(case, seed=seed, magyc_py=py, magyc_reason=reason) for case in CASES}
    verdicts = {}
    for view in VIEWS:
        print(f"\n-- {view}: " + ("every swing against the GPS course corrected for the full fit's current"
                                  if view == SAME_REFERENCE else
                                  "paper and magyc swing against the raw GPS course, full against its corrected one"))
        print(format_table(results, view))
        verdicts[view] = {case: verdict_of(views[view]) for case, views in results.items()}
        print(f"full against the best other row on heading RMS ({view}): {format_verdict(verdicts[view])}")
    for k, why in MAGYC_NOT_RUN.items():
        print(f"not run: {k} — {why}")
    from bench import models_thruster  # issue 16: the thruster-current scenario, its own rows
    thruster = models_thruster.main(["--quick"] if "--quick" in argv else [])
    return {"results": results, "verdict": verdicts, "magyc": reason, "not_run": MAGYC_NOT_RUN,
            "thruster": thruster}


if __name__ == "__main__":
    main()
