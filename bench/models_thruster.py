"""The ``bench models`` thruster scenario (issue 16): thruster-current compensation.

The simulator's ``thruster`` preset (calibration.simulate.thruster_truth: the paper's
axis-aligned vehicle plus a body-fixed field of (55, −40, 120) nT per A, current
I = 1 + 3 v² A; the spin test ends with thruster steps of 0-20 A at four headings; the
out-and-back's swing runs at 1.0/1.5/2.0 m/s and its return leg at 1.2 m/s; the validation
survey at 0.6/1.8/3.0 m/s), 10 Hz. Rows, scored like bench_models.score on the validation trial's
under-way samples against the simulator's TRUE heading (the currents passed where the
coefficients compensate them):

- paper: calibration.method.calibrate, no current term;
- paper + current term: the same with ``CalibrationSettings(estimate_currents=True)`` (the sphere
  fit estimates cₖ jointly with b and s; back-stepping and swing on the compensated readings);
- full without the term: calibration.full.full_fit with ``estimate_currents=False``;
- full with the term: calibration.full.full_fit (cₖ estimated jointly, with its covariance);
- compassmot + paper: ArduPilot's ``compassmot`` idea — the per-amp field change by least
  squares on the spin test's still thruster steps (calibration.current.compassmot_fit) — then
  the paper's method on the compensated readings.

Also reported: each estimate's cₖ error against the truth [sensor units A⁻¹].

    python -m bench models          # runs this after the other cases
    python -m bench.models_thruster
"""

from __future__ import annotations

import sys
import time

import numpy as np

ROWS = ("paper", "paper + current term", "full without the term", "full with the term", "compassmot + paper")
CASE = "thruster (55/−40/120 nT/A)"


def score_with_currents(validation_sim, coefficients) -> dict:
    """Heading RMS / max vs the true heading [deg] and field-vector RMS [nT], under way."""
    uw = validation_sim.underway
    t = validation_sim.trial
    cur = {k: v[uw] for k, v in t.currents.items()}
    psi = coefficients.heading_deg(t.mag[uw], t.roll_deg[uw], t.pitch_deg[uw], cur)
    e = (psi - validation_sim.true_heading_deg[uw] + 180.0) % 360.0 - 180.0
    d = coefficients.field_nT(t.mag[uw], cur) - validation_sim.true_field_b_nT[uw]
    return {"heading_rms_deg": float(np.sqrt(np.mean(e ** 2))), "heading_max_deg": float(np.abs(e).max()),
            "field_rms_nT": float(np.sqrt(np.mean(np.sum(d ** 2, axis=1))))}


def _still_groups(spin_trial) -> np.ndarray:
    t = spin_trial.time_s
    groups = np.full(t.size, -1)
    for g, (a, b, _) in enumerate(spin_trial.extra.get("thruster_still", [])):
        groups[(t >= a) & (t <= b)] = g
    return groups


def run_thruster_case(*, seed: int = 0, rate_hz: float = 10.0) -> dict:
    from calibration.coefficients import CoefficientSet
    from calibration.current import compassmot_fit, compensated_trial, nominal_currents_a, with_nominal
    from calibration.full import FullFitSettings, _underway_mask, full_fit
    from calibration.method import CalibrationSettings, calibrate
    from calibration.simulate import simulate_fleet_vehicle

    v = simulate_fleet_vehicle("BENCH-thruster", preset="thruster", seed=seed, rate_hz=rate_hz)
    spin, oab, val = v.calibration.trial, v.out_and_back.trial, v.validation.trial
    truth_c = v.calibration.truth.current_comp_raw_per_A()
    rows = {}

    def c_error(coefficients: CoefficientSet):
        if not coefficients.current_comp:
            return None
        return {c.name: float(np.linalg.norm(np.asarray(c.raw_per_A) - truth_c[c.name]))
                for c in coefficients.current_comp}

    def timed(name, fn):
        t = time.perf_counter()
        coefficients = fn()
        rows[name] = {**score_with_currents(v.validation, coefficients), "fit_s": time.perf_counter() - t,
                      "c_error_raw_per_A": c_error(coefficients)}

    timed("paper", lambda: calibrate(spin, oab, val).coefficients)
    timed("paper + current term", lambda: calibrate(spin, oab, val, CalibrationSettings(estimate_currents=True))
          .coefficients)
    timed("full without the term", lambda: full_fit(spin, oab, settings=FullFitSettings(estimate_currents=False))
          .coefficients())
    timed("full with the term", lambda: full_fit(spin, oab).coefficients())

    def compassmot_then_paper():
        comp = compassmot_fit(spin.mag, spin.currents, _still_groups(spin), list(spin.currents))
        comp = with_nominal(comp, nominal_currents_a(oab, list(spin.currents), _underway_mask(oab, 0.5)))
        r = calibrate(compensated_trial(spin, comp), compensated_trial(oab, comp))
        c = r.coefficients
        return CoefficientSet(c.bias, c.scale, c.swing_rad, c.model, c.soft_iron, c.gps_delay_s, comp)

    timed("compassmot + paper", compassmot_then_paper)
    return rows


def format_thruster_table(rows: dict) -> str:
    lines = [f"{'case':<27} {'method':<22} {'hdg RMS [deg]':>13} {'hdg max [deg]':>13} {'|ΔH| RMS [nT]':>14} "
             f"{'|Δc| [units/A]':>14}"]
    lines.append("-" * len(lines[0]))
    for name in ROWS:
        r = rows[name]
        ce = r.get("c_error_raw_per_A")
        ce = "—" if not ce else ", ".join(f"{v:.3f}" for v in ce.values())
        lines.append(f"{CASE:<27} {name:<22} {r['heading_rms_deg']:>13.4f} {r['heading_max_deg']:>13.3f} "
                     f"{r['field_rms_nT']:>14.1f} {ce:>14}")
    return "\n".join(lines)


def verdict(rows: dict) -> dict:
    """The issue's target: with compensation ≤ 0.15° where the uncompensated fits are above 1°."""
    best_comp = min(rows[k]["heading_rms_deg"] for k in ("full with the term", "paper + current term"))
    worst_plain = min(rows[k]["heading_rms_deg"] for k in ("paper", "full without the term"))
    return {"best_compensated_heading_rms_deg": best_comp, "best_uncompensated_heading_rms_deg": worst_plain,
            "target_met": bool(best_comp <= 0.15 and worst_plain > 1.0),
            "factor_full_with_vs_without": rows["full without the term"]["heading_rms_deg"]
            / rows["full with the term"]["heading_rms_deg"]}


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    rows = run_thruster_case(rate_hz=5.0 if "--quick" in argv else 10.0)
    print(format_thruster_table(rows))
    v = verdict(rows)
    print(f"thruster: compensated {v['best_compensated_heading_rms_deg']:.3f}° against uncompensated "
          f"{v['best_uncompensated_heading_rms_deg']:.3f}° (target ≤ 0.15° where > 1°: "
          f"{'met' if v['target_met'] else 'NOT met'})")
    return {"results": rows, "verdict": v}


if __name__ == "__main__":
    main()
