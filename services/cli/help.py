"""One wording for every ``magcal`` option: the help texts options share across commands.

An option declared without ``help=`` gets its text here, by (command, destination) first and
then by destination alone, so ``--vehicle`` or ``--since`` read the same in every command.
:func:`fill_missing_help` is applied once to the finished parser; a test walks every command
and checks that no option is left without help and that time options give their format.

May import: the standard library only.
"""

from __future__ import annotations

import argparse

#: The format every time option accepts (storage's ``_as_utc``: ISO-8601, no zone = UTC).
TIME_FORMAT = "ISO-8601 UTC, e.g. 2026-01-31 or 2026-01-31T12:00:00Z"

#: Help by destination, for every command that has the option.
BY_DEST = {
    "vehicle": "vehicle id, e.g. AUV-01 (letters, digits, '.', '_', '-')",
    "version": "coefficient version number (1, 2, ...; see `magcal history --vehicle ID`)",
    "since": f"only what happened at or after this time ({TIME_FORMAT})",
    "until": f"only what happened at or before this time ({TIME_FORMAT})",
    "file": "the log file",
    "calibration_trial": "trial id of the spin test (default: the vehicle's newest calibration trial)",
    "out_and_back_trial": "trial id of the out-and-back run (default: the vehicle's newest)",
    "validation_trial": "trial id of the validation survey (default: the vehicle's newest, if any)",
    "host": "address to listen on (default MAGCAL_API_HOST, 127.0.0.1)",
    "port": "port to listen on (default MAGCAL_API_PORT, 8000)",
    "workers": "uvicorn worker processes (default MAGCAL_API_WORKERS, 1)",
    "dir": "the inbox folder; logs go at DIR/<vehicle_id>/<kind>/<name>.csv|.parquet|.BIN|.tlog",
    "label": "a free-text label shown in `magcal token list` and in the audit log",
    "token_id": "the token's id (tok_..., from `magcal token list`), not its secret",
    "run_id": "a calibration run id (run_..., from `magcal runs` or `magcal history`)",
    "path": "the private key file to create (PEM, mode 0600)",
    "output": "the file to write",
    "kind": "trial kind: calibration (spin test), out_and_back, validation or mission",
    "limit": "show at most this many rows, newest first (default 50)",
    "client_args": "the vehicle client's options (`magcal vehicle-sync --help` lists them)",
}

#: Help by (command, destination), where one command means something more specific.
BY_COMMAND = {
    ("ingest", "file"): "the trial log: CSV or Parquet in the docs/trial-log.md contract, or an ArduPilot .BIN/.tlog",
    ("apply", "file"): "the log to calibrate (.csv or .parquet with mag_x/y/z, roll_deg, pitch_deg)",
    ("token", "vehicle"): "the vehicle a vehicle token may read (required with --role vehicle)",
    ("create", "vehicle"): "the vehicle a vehicle token may read (required with --role vehicle)",
    ("create", "role"): "vehicle (its own coefficients), engineer (everything else) or admin (tokens)",
    ("report", "vehicle"): "write the history report of this vehicle instead of a run report",
    ("report", "fleet"): "write the fleet report instead of a run report",
    ("report", "run_id"): "the calibration run to report on (run_..., from `magcal runs`)",
    ("coefficients", "version"): "a given version (default: the published one)",
    ("apply", "version"): "apply this version (default: the published one)",
}


def _help_for(command: str, action: argparse.Action) -> str | None:
    return BY_COMMAND.get((command, action.dest)) or BY_DEST.get(action.dest)


def fill_missing_help(parser: argparse.ArgumentParser, command: str = "") -> None:
    """Give every option of ``parser`` and its sub-commands without help text the shared one."""
    for action in parser._actions:  # argparse has no public walk of its actions
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                fill_missing_help(sub, name)
            continue
        if action.help is None:
            action.help = _help_for(command, action)


def options_without_help(parser: argparse.ArgumentParser, path: str = "magcal") -> list[str]:
    """``command option`` for every option still without help text (empty when complete)."""
    missing = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                missing += options_without_help(sub, f"{path} {name}")
            continue
        if action.help is None or not str(action.help).strip():
            missing.append(f"{path} {'/'.join(action.option_strings) or action.dest}")
    return missing


__all__ = ["fill_missing_help", "options_without_help", "TIME_FORMAT"]
