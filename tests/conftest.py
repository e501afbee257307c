"""Shared test settings: Prefect's environment is set before anything imports it.

``MAGCAL_TEST_WORKERS=2 bash scripts/test.sh`` runs the whole suite on two pytest-xdist workers
(``-n 2 --dist loadfile``): each worker then gets a PREFECT_HOME of its own (``<PREFECT_HOME>/gw0``, ``gw1``),
so the temporary Prefect servers that two workers' flow commands start at the same time never
share one SQLite database.
"""

import os

os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "90")
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("DO_NOT_TRACK", "1")

_XDIST_WORKER = os.environ.get("PYTEST_XDIST_WORKER")  # "gw0", "gw1", … under pytest-xdist; unset otherwise
if _XDIST_WORKER:
    _prefect_home = os.environ.get("PREFECT_HOME") or os.path.join(os.path.expanduser("~"), ".prefect")
    os.environ["PREFECT_HOME"] = os.path.join(_prefect_home, _XDIST_WORKER)
    # Made now: a temporary server started before anything else made it (the API's background
    # calibration, tests/services/test_api.py) cannot open its database in a missing folder.
    os.makedirs(os.environ["PREFECT_HOME"], exist_ok=True)
