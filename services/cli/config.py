"""``magcal config``: every ``MAGCAL_*`` setting, its value here, its default and what it does,
and the Prefect server the flow commands use. Needs no store and never imports Prefect.

May import: config.settings, services.cli (exits, output), the standard library.
"""

from __future__ import annotations

import os

from config.settings import get_settings, settings_table
from services.cli.exits import EXIT_OK
from services.cli.output import table


def cmd_config(args, out) -> int:
    current = get_settings(fresh=True)
    rows = [{"variable": var, "value": str(getattr(current, var[len("MAGCAL_"):].lower())), "default": default,
             "description": desc} for var, default, desc in settings_table()]
    prefect = {"PREFECT_API_URL": os.environ.get("PREFECT_API_URL") or "(unset: ephemeral local backend)"}
    out.result({"settings": rows, "prefect": prefect},
               table(rows, ["variable", "value", "description"], cut=False) + f"\nPREFECT_API_URL  {prefect['PREFECT_API_URL']}")
    return EXIT_OK


__all__ = ["cmd_config"]
