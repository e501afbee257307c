"""``magcal calibrate --level spin|backstep`` and ``magcal min-level`` (issue 17).

- ``calibrate --level spin`` calibrates a vehicle from its spin test alone
  (:func:`pipelines.spin_level.calibrate_spin_level`);
- ``calibrate --level backstep`` from its spin test and out-and-back run without the swinging
  fit (:func:`pipelines.backstep_level.calibrate_backstep_level`);
- without ``--level``, a vehicle that has a spin test but no out-and-back run is refused in one
  line that names what is missing and mentions ``--level spin``, and one whose trials lack what
  the swing needs (:func:`pipelines.level_choice.swing_missing`) in one line that mentions
  ``--level backstep``;
- ``min-level --vehicle V [--set LEVEL --reason TEXT]`` shows or sets the lowest level the
  automatic processing produces for the vehicle (``swing``, the whole method, by default).

May import: services.cli.common, storage, pipelines (lazily), the standard library.
"""

from __future__ import annotations

import time

from calibration.names import LEVELS
from services.cli import common as cli_common
from services.cli.common import EXIT_OK, EXIT_REJECTED, PreconditionError
from services.cli.text import calibration_summary_text

#: The levels ``magcal calibrate --level`` runs (and ``min-level --set`` sets): calibration.names'.
CALIBRATE_LEVELS = LEVELS


def level_preconditions(store, args, level: str) -> dict[str, str]:
    """The trials ``magcal calibrate --level LEVEL [--sensor ID]`` calibrates, every refusal told
    before Prefect starts: the vehicle is known, the trials named exist (told by their option),
    then the level's and the sensor's checks, which the API's calibrate makes too
    (:func:`services.calibration_request.checked_calibration_trials`)."""
    # storage and pipelines.runs (~1.5 s: DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from services.calibration_request import checked_calibration_trials, refuse_trials_beside_the_spin_test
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


def calibrate_backstep(args, out, store, prepare_prefect, flows_imported) -> int:
    """``magcal calibrate --level backstep``: exit 0 when published, 1 otherwise (candidate, rejected)."""
    trials = level_preconditions(store, args, "backstep")
    prepare_prefect(out)
    from pipelines.backstep_level import calibrate_backstep_level  # Prefect: after prepare_prefect
    flows_imported(out)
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


def calibrate_spin(args, out, store, prepare_prefect, flows_imported) -> int:
    """``magcal calibrate --level spin``: exit 0 when published, 1 otherwise (candidate, rejected)."""
    # cli_text imports calibration (numpy, ~0.3 s): not for --help
    from services.cli.text import calibration_summary_text
    trials = level_preconditions(store, args, "spin")
    prepare_prefect(out)
    # Prefect loads in ~2 s: only the flow commands import it
    from pipelines.spin_level import calibrate_spin_level
    flows_imported(out)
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


def check_document_sensor(document: dict, sensor: str | None) -> None:
    """Refuse a document made for another magnetometer than ``sensor`` (None: not checked)."""
    if sensor is None:
        return
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.sensors import check_sensor_id, document_sensor_id
    check_sensor_id(sensor)
    made_for = document_sensor_id(document)
    if made_for != sensor:
        raise PreconditionError(f"version {document.get('version')} of {document.get('vehicle_id')} was made for "
                                f"magnetometer {made_for}, not {sensor}: its coefficients are not applied to another "
                                "sensor; calibrate that sensor (ingest its trials with --sensor)")


def cmd_min_level(args, out) -> int:
    # a cycle: cli_admin imports services.cli's _store and _table (see README-proposed-imports.md)
    from services.cli.admin import _store, cli_actor, known_vehicle
    store = _store(args)
    vehicle_id = known_vehicle(store, args.vehicle)
    if args.set is None:
        setting = store.versions.min_level(vehicle_id)
    else:
        if not args.reason or not args.reason.strip():
            raise PreconditionError("--set needs --reason TEXT (why this vehicle is calibrated at a lower level)")
        setting = store.versions.set_min_level(vehicle_id, args.set, actor=cli_actor(), reason=args.reason)
    by = f" (set by {setting['set_by']} at {setting['set_at']}: {setting['reason']})" if setting["set_by"] else \
        " (the default: the whole method)"
    out.result(setting, f"{vehicle_id}: automatic processing calibrates at level {setting['min_level']} or above{by}")
    return EXIT_OK


def register(add) -> None:
    """Add ``min-level`` to ``magcal``'s parser; ``add(name, func, help)`` is build_parser's."""
    p = add("min-level", cmd_min_level, "show or set a vehicle's lowest calibration level for automatic processing "
            "(spin < backstep < swing; default swing, the whole method)")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--set", choices=LEVELS,
                   help="the level to set: spin calibrates each new spin test from the spin test alone; backstep "
                        "calibrates a trial set without GPS course on its out-and-back run without the swing")
    p.add_argument("--reason", help="why (kept with the setting; required with --set)")


__all__ = ["level_preconditions", "CALIBRATE_LEVELS", "full_method_preconditions", "calibrate_spin", "calibrate_backstep",
           "check_document_sensor", "cmd_min_level",
           "register"]
