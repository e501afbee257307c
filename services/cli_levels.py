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

May import: services.cli_common, storage, pipelines (lazily), the standard library.
"""

from __future__ import annotations

import time

from services import cli_common
from services.cli_common import EXIT_OK, EXIT_REJECTED, PreconditionError
from services.cli_text import calibration_summary_text

#: The levels ``magcal calibrate --level`` runs.
CALIBRATE_LEVELS = ("spin", "backstep", "swing")


def full_method_preconditions(store, args) -> dict[str, str]:
    """The full method's preconditions (the trials they checked, by kind); a vehicle with a spin
    test but no out-and-back run is refused with the way to calibrate it anyway."""
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.errors import NotFoundError
    pick_sensor_trials(store, args)
    try:
        trials = cli_common.calibration_preconditions(store, args.vehicle, args.calibration_trial,
                                                      args.out_and_back_trial, args.validation_trial)
    except NotFoundError as e:
        if args.out_and_back_trial is None and "no out_and_back" in str(e):
            spins, _ = store.trials.list(args.vehicle, kind="calibration", limit=1)
            if spins:
                raise PreconditionError(
                    f"vehicle {args.vehicle} has a spin test ({spins[0].trial_id}) but no out_and_back trial, which "
                    "the back-stepping and the swing fit need (an out-and-back run with GPS course); calibrate from "
                    f"the spin test alone with `magcal calibrate --vehicle {args.vehicle} --level spin`") from None
        raise
    # pipelines/__init__ sets Prefect's environment: only calibrate imports it, after its preconditions.
    from pipelines.level_choice import backstep_hint, swing_missing
    missing = swing_missing(store, args.vehicle, trials)
    if missing is not None:
        raise PreconditionError(f"vehicle {args.vehicle} cannot be calibrated by the whole method: {missing}; "
                                f"calibrate without the swinging fit with {backstep_hint(args.vehicle)}")
    return trials


def calibrate_backstep(args, out, store, prepare_prefect, flows_imported) -> int:
    """``magcal calibrate --level backstep``: exit 0 when published, 1 otherwise (candidate, rejected)."""
    trials = cli_common.calibration_preconditions(store, args.vehicle, args.calibration_trial,
                                                  args.out_and_back_trial, args.validation_trial)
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


def pick_sensor_trials(store, args, kinds=("calibration", "out_and_back", "validation")) -> None:
    """``calibrate --sensor ID``: the trials not named on the command line become that
    magnetometer's newest (:func:`storage.sensors.latest_trials_of_sensor`)."""
    if getattr(args, "sensor", None) is None:
        return
    from storage.sensors import latest_trials_of_sensor  # storage loads in ~1.5 s: not for --help or config
    cli_common.known_vehicle(store, args.vehicle)
    found = latest_trials_of_sensor(store, args.vehicle, args.sensor, kinds)
    for kind, attribute in (("calibration", "calibration_trial"), ("out_and_back", "out_and_back_trial"),
                            ("validation", "validation_trial")):
        if kind in kinds and getattr(args, attribute) is None and kind in found:
            setattr(args, attribute, found[kind])
    if "calibration" not in found:
        raise PreconditionError(f"vehicle {args.vehicle} has no spin test (calibration trial) logged by magnetometer "
                                f"{args.sensor} (nor an unnamed one): ingest one with --sensor {args.sensor}")


def calibrate_spin(args, out, store, prepare_prefect, flows_imported) -> int:
    """``magcal calibrate --level spin``: exit 0 when published, 1 otherwise (candidate, rejected)."""
    # cli_text imports calibration (numpy, ~0.3 s): not for --help
    from services.cli_text import calibration_summary_text
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.errors import NotFoundError
    if args.out_and_back_trial is not None or args.validation_trial is not None:
        raise PreconditionError("--level spin uses the spin test alone: leave out --out-and-back-trial and "
                                "--validation-trial")
    cli_common.known_vehicle(store, args.vehicle)
    pick_sensor_trials(store, args, kinds=("calibration",))
    # Prefect loads in ~2 s: only the flow commands import it
    from pipelines.spin_level import latest_spin_test
    try:
        latest_spin_test(store, args.vehicle, args.calibration_trial)
    except ValueError as e:
        raise PreconditionError(str(e)) from None
    except NotFoundError:
        raise
    prepare_prefect(out)
    # Prefect loads in ~2 s: only the flow commands import it
    from pipelines.spin_level import calibrate_spin_level
    flows_imported(out)
    started = time.perf_counter()
    outcome = calibrate_spin_level(args.vehicle, args.calibration_trial, home=args.home)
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
    from services.cli_admin import _store, cli_actor, known_vehicle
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
    p.add_argument("--set", choices=("spin", "backstep", "swing"),
                   help="the level to set: spin calibrates each new spin test from the spin test alone; backstep "
                        "calibrates a trial set without GPS course on its out-and-back run without the swing")
    p.add_argument("--reason", help="why (kept with the setting; required with --set)")


__all__ = ["pick_sensor_trials", "CALIBRATE_LEVELS", "full_method_preconditions", "calibrate_spin", "calibrate_backstep",
           "check_document_sensor", "cmd_min_level",
           "register"]
