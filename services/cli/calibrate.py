"""``magcal calibrate [--level spin|backstep|swing]``: the preconditions, told before Prefect
starts, then the level's flow (issue 17).

- ``calibrate`` (level swing, the whole method) runs :func:`pipelines.flows.calibrate_vehicle`;
- ``calibrate --level spin`` calibrates a vehicle from its spin test alone
  (:func:`pipelines.spin_level.calibrate_spin_level`);
- ``calibrate --level backstep`` from its spin test and out-and-back run without the swinging
  fit (:func:`pipelines.backstep_level.calibrate_backstep_level`);
- without ``--level``, a vehicle that has a spin test but no out-and-back run is refused in one
  line that names what is missing and mentions ``--level spin``, and one whose trials lack what
  the swing needs (:func:`pipelines.level_choice.swing_missing`) in one line that mentions
  ``--level backstep``;

Each level's flow is imported only once its preconditions passed
(:func:`services.cli.prefect_setup.load_flows`): a refusal answers in a second, in one line.

May import: services.cli (common, exits, text, prefect_setup), services.calibration_request, storage,
the standard library; the flows through :func:`services.cli.prefect_setup.load_flows`.
"""

from __future__ import annotations

import time

from services.calibration_request import checked_calibration_trials, refuse_trials_beside_the_spin_test
from services.cli import common as cli_common
from services.cli.exits import EXIT_OK, EXIT_REJECTED
from services.cli.prefect_setup import load_flows
from services.cli.text import calibration_summary_text


def cmd_calibrate(args, out) -> int:
    store = cli_common.existing_store(args)
    if args.level == "spin":  # issue 17: the spin test alone
        return calibrate_spin(args, out, store)
    if args.level == "backstep":  # issue 17: without the swinging fit
        return calibrate_backstep(args, out, store)
    with store.session():  # the preconditions' half-dozen catalog reads on one connection
        trials = full_method_preconditions(store, args)
    calibrate_vehicle = load_flows("pipelines.flows", out, args.home_path).calibrate_vehicle
    started = time.perf_counter()
    # The trials the preconditions checked, by id: the flow calibrates exactly those (a trial
    # ingested meanwhile does not slip in) without looking the latest set up again.
    outcome = calibrate_vehicle(args.vehicle, trials["calibration"], trials["out_and_back"], trials.get("validation"),
                                tolerance_nt=args.tolerance_nt, home=args.home)
    out.progress(f"calibration finished in {time.perf_counter() - started:.1f} s")
    doc = dict(outcome["document"], run_id=outcome.get("run_id"))
    if args.json:
        out.result(dict(doc, reasons=outcome["reasons"], reused=outcome["reused"]))
    else:
        out.result(None, calibration_summary_text(outcome, home=args.home))
    return EXIT_OK if outcome["status"] == "published" else EXIT_REJECTED


def level_preconditions(store, args, level: str) -> dict[str, str]:
    """The trials ``magcal calibrate --level LEVEL [--sensor ID]`` calibrates, every refusal told
    before Prefect starts: the vehicle is known, the trials named exist (told by their option),
    then the level's and the sensor's checks, which the API's calibrate makes too
    (:func:`services.calibration_request.checked_calibration_trials`)."""
    named = {"calibration": args.calibration_trial, "out_and_back": args.out_and_back_trial,
             "validation": args.validation_trial}
    refuse_trials_beside_the_spin_test(level, named)
    cli_common.known_vehicle(store, args.vehicle)
    cli_common.named_trials_exist(store, args.calibration_trial, args.out_and_back_trial, args.validation_trial)
    return checked_calibration_trials(store, args.vehicle, level, getattr(args, "sensor", None), named)


def full_method_preconditions(store, args) -> dict[str, str]:
    """The whole method's preconditions (the trials they checked, by kind): a vehicle with a spin
    test but no out-and-back run, or trials without what the swing needs, is refused with the way
    to calibrate it anyway (:func:`level_preconditions` at level swing)."""
    return level_preconditions(store, args, "swing")


def calibrate_backstep(args, out, store) -> int:
    """``magcal calibrate --level backstep``: exit 0 when published, 1 otherwise (candidate, rejected)."""
    trials = level_preconditions(store, args, "backstep")
    calibrate_backstep_level = load_flows("pipelines.backstep_level", out, args.home_path).calibrate_backstep_level
    started = time.perf_counter()
    outcome = calibrate_backstep_level(args.vehicle, trials["calibration"], trials["out_and_back"],
                                       trials.get("validation"), tolerance_nt=args.tolerance_nt, home=args.home)
    out.progress(f"backstep-level calibration finished in {time.perf_counter() - started:.1f} s")
    if args.json:
        out.result(dict(outcome["document"], run_id=outcome.get("run_id"), reasons=outcome["reasons"],
                        reused=outcome["reused"]))
    else:
        quality = (outcome["document"] or {}).get("quality") or {}
        checked = "heading checked against GPS course" if quality.get("heading_validated") else \
            "heading not checked against GPS course"
        out.result(None, calibration_summary_text(outcome, home=args.home) + "\n  level: backstep (spin test and "
                   f"out-and-back corrections, no swing against GPS course; {checked})")
    return EXIT_OK if outcome["status"] == "published" else EXIT_REJECTED


def calibrate_spin(args, out, store) -> int:
    """``magcal calibrate --level spin``: exit 0 when published, 1 otherwise (candidate, rejected)."""
    trials = level_preconditions(store, args, "spin")
    calibrate_spin_level = load_flows("pipelines.spin_level", out, args.home_path).calibrate_spin_level
    started = time.perf_counter()
    outcome = calibrate_spin_level(args.vehicle, trials["calibration"], home=args.home)
    out.progress(f"spin-level calibration finished in {time.perf_counter() - started:.1f} s")
    if args.json:
        out.result(dict(outcome["document"], run_id=outcome.get("run_id"), reasons=outcome["reasons"],
                        reused=outcome["reused"]))
    else:
        out.result(None, calibration_summary_text(outcome, home=args.home) + "\n  level: spin (spin test only: no "
                   "out-and-back correction, no swing against GPS course)")
    return EXIT_OK if outcome["status"] == "published" else EXIT_REJECTED


__all__ = ["cmd_calibrate", "level_preconditions", "full_method_preconditions", "calibrate_spin", "calibrate_backstep"]
