"""``magcal vehicle remove ID``: remove a vehicle created by mistake (issue 27), audited.

Refused in one line while the vehicle is in service (a published version, a running
calibration, an active token); see :mod:`storage.vehicle_removal` for what goes and what stays.

May import: storage, services.cli (common, exits), the standard library.
"""

from __future__ import annotations

from services.cli import common as cli_common
from services.cli.exits import EXIT_OK
from storage.vehicle_removal import remove_vehicle


def cmd_vehicle(args, out) -> int:
    store = cli_common.open_existing_store(args.home_path)
    vehicle_id = cli_common.known_vehicle(store, args.vehicle_id)
    removal = remove_vehicle(store, vehicle_id, actor=cli_common.cli_actor(), reason=args.reason)
    out.result(removal.to_dict(), removal.line())
    return EXIT_OK


__all__ = ["cmd_vehicle"]
