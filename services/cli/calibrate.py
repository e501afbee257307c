"""``magcal calibrate [--level spin|backstep|swing]``: the preconditions, told before Prefect
starts, then the one calibration flow (:func:`pipelines.flows.calibrate`) at that level.

- ``--level swing`` (the default) runs the whole method; ``--level spin`` calibrates a vehicle
  from its spin test alone, ``--level backstep`` from its spin test and out-and-back run without
  the swinging fit (:data:`calibration.levels.LEVEL_TABLE`);
- without ``--level``, a vehicle that has a spin test but no out-and-back run is refused in one
  line that names what is missing and mentions ``--level spin``, and one whose trials lack what
  the swing needs (:func:`fleet.level_choice.swing_missing`) in one line that mentions
  ``--level backstep``.

The flow runs one of two ways (docs/running.md, "Two ways to run a flow"): **submitted** to the
worker of a running ``magcal up`` on this store (:func:`pipelines.automation.calibrate_and_follow`,
:mod:`pipelines.submission`: the worker has
imported everything once; this command follows the run in the store and prints each step's
line), or, with no worker serving the store, **in this process**. ``-v`` always runs it here
(Prefect's own lines are this process's). Prefect and the flows are imported only once the
preconditions passed (:func:`services.cli.prefect_setup.load_flows`): a refusal answers in a
second, in one line.

May import: services.cli (common, exits, text, prefect_setup, service_file), fleet, calibration,
the standard library; Prefect and the flows through :func:`services.cli.prefect_setup.load_flows`.
"""

from __future__ import annotations

import os
import time

from calibration.levels import level_of
from calibration.names import LevelName
from fleet.calibration_request import checked_calibration_trials
from services.cli import common as cli_common
from services.cli.exits import EXIT_OK, EXIT_REJECTED
from services.cli.prefect_setup import load_flows
from services.cli.service_file import adopt_running_service, read_running_service
from services.cli.text import calibration_summary_text


#: How the command line names each trial it was given (a trial the store lacks is told so).
TRIAL_OPTIONS = {"calibration": "--calibration-trial", "out_and_back": "--out-and-back-trial",
                 "validation": "--validation-trial"}


def cmd_calibrate(args, out) -> int:
    """``magcal calibrate --vehicle V [--level L]``: exit 0 when published, 1 otherwise (candidate,
    rejected)."""
    store = cli_common.existing_store(args)
    with store.session():  # the preconditions' half-dozen catalog reads on one connection
        trials = level_preconditions(store, args, args.level)
    started = time.perf_counter()
    if not out.verbose and served_by_up(args.home_path, out.progress):
        automation = load_flows("pipelines.automation", out, args.home_path)
        outcome = automation.calibrate_and_follow(store, args.vehicle, trials, args.tolerance_nt, args.level,
                                                  out.progress)
    else:
        flows = load_flows("pipelines.flows", out, args.home_path)
        # The trials the preconditions checked, by id: the flow calibrates exactly those (a trial
        # ingested meanwhile does not slip in) without looking the latest set up again.
        outcome = flows.calibrate(args.level, args.vehicle, trials["calibration"], trials.get("out_and_back"),
                                  trials.get("validation"), tolerance_nt=args.tolerance_nt, home=args.home)
    out.progress(f"{calibration_name(args.level)} finished in {time.perf_counter() - started:.1f} s")
    if args.json:
        out.result(dict(outcome["document"], run_id=outcome.get("run_id"), reasons=outcome["reasons"],
                        reused=outcome["reused"]))
    else:
        out.result(None, calibration_summary_text(outcome, home=args.home) + level_line(outcome))
    return EXIT_OK if outcome["status"] == "published" else EXIT_REJECTED


def served_by_up(home, progress) -> bool:
    """True when a running ``magcal up`` serves this store and this process talks to its Prefect
    server: PREFECT_API_URL unset (then up's is adopted here, once: the flows' set-up finds it
    set), or already up's. Its worker takes the calibration."""
    if not os.environ.get("PREFECT_API_URL"):
        return adopt_running_service(home, progress) is not None
    service = read_running_service(home)
    return service is not None and os.environ["PREFECT_API_URL"] == service["prefect_api_url"]


def level_preconditions(store, args, level: str) -> dict[str, str]:
    """The trials ``magcal calibrate --level LEVEL [--sensor ID]`` calibrates, every refusal told
    before Prefect starts: the vehicle is known, the trials named exist (told by their option),
    then the level's and the sensor's checks, which the API's calibrate makes too
    (:func:`fleet.calibration_request.checked_calibration_trials`)."""
    named = {"calibration": args.calibration_trial, "out_and_back": args.out_and_back_trial,
             "validation": args.validation_trial}
    return checked_calibration_trials(store, args.vehicle, level, getattr(args, "sensor", None), named,
                                      named_by=TRIAL_OPTIONS)


def calibration_name(level: str) -> str:
    """How the progress line names a calibration at ``level``: the whole method's plainly."""
    return "calibration" if level == LevelName.SWING else f"{level}-level calibration"


def level_line(outcome: dict) -> str:
    """The summary's line saying what a version below the whole method went through ("" for swing)."""
    level = outcome.get("level") or LevelName.SWING
    if level == LevelName.SWING:
        return ""
    line = f"\n  level: {level} ({level_of(level).went_through}"
    if level == LevelName.BACKSTEP:
        quality = (outcome.get("document") or {}).get("quality") or {}
        line += "; heading checked against GPS course" if quality.get("heading_validated") else \
            "; heading not checked against GPS course"
    return line + ")"


__all__ = ["cmd_calibrate", "level_preconditions", "served_by_up", "TRIAL_OPTIONS", "calibration_name", "level_line"]
