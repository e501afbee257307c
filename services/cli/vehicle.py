"""``magcal vehicle remove ID``: remove a vehicle created by mistake (issue 27), audited.

Refused in one line while the vehicle is in service (a published version, a running
calibration, an active token); see :mod:`storage.vehicle_removal` for what goes and what stays.

May import: services.cli.common, services.cli.admin (its actor), storage (lazily), the standard library.
"""

from __future__ import annotations

from services.cli import common as cli_common


def cmd_vehicle(args, out) -> int:
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.vehicle_removal import remove_vehicle
    # a cycle at import time: cli_admin imports services.cli, which registers this command
    from services.cli.admin import cli_actor

    store = cli_common.open_existing_store(args.home_path)
    vehicle_id = cli_common.known_vehicle(store, args.vehicle_id)
    removal = remove_vehicle(store, vehicle_id, actor=cli_actor(), reason=args.reason)
    out.result(removal.to_dict(), removal.line())
    return cli_common.EXIT_OK


def add_vehicle_command(sub, common) -> None:
    """Register ``magcal vehicle remove`` on the CLI's sub-parsers (``common``: --home, --json)."""
    p = sub.add_parser("vehicle", parents=[common], help="remove a vehicle created by mistake",
                       description="remove a vehicle created by mistake (audited; refused while it has published "
                       "coefficients)")
    p.set_defaults(func=cmd_vehicle)
    vsub = p.add_subparsers(dest="vehicle_command", required=True, metavar="ACTION")
    r = vsub.add_parser("remove", parents=[common], help="remove the vehicle, its trials, runs, unpublished versions "
                        "and drift checks (refused while it has published coefficients)",
                        description="remove the vehicle, its trials, runs, unpublished versions and drift checks; "
                        "its audit log stays")
    r.add_argument("vehicle_id", metavar="ID", help="the vehicle to remove")
    r.add_argument("--reason", required=True, help="why (kept in the audit log)")
