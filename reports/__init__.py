"""Reports a calibration engineer reads and pins up: one calibration run, a vehicle's history,
the fleet (issue 6).

Every page is one self-contained HTML file: inline CSS with a print stylesheet, figures as
base64 PNG data URIs, no fonts, scripts or images fetched from anywhere. The only script is an
inline one that marks ``<body data-images-ok="yes|no">`` once every figure has decoded, which
the browser test reads back.

The functions take plain data — the run, version, drift-check and audit rows as the store
returns them (dicts and lists), and :class:`calibration.TrialData` for the time series — so this
package imports ``calibration``, matplotlib (Agg backend, set here before pyplot is imported),
numpy and the standard library, and never the storage layer.

Each lives in its module (importing ``reports`` alone does not load pyplot):

    run_report_html(run, trials, document=None) -> str        reports.run_report
    run_figures(run, trials) -> {name: PNG bytes}              reports.run_report
    run_report_from_result(result, trials, vehicle_id=...)     reports.run_report
    history_report_html(vehicle_id, versions, drift_checks, audit) -> str   reports.history
    history_figures(vehicle_id, versions, drift_checks, audit) -> {name: PNG bytes}
    fleet_report_html(summary, now=None) -> str                reports.fleet
    fleet_figures(summary, now=None) -> {name: PNG bytes}
    write_report(html, path) -> Path                           (atomic write)
"""

from __future__ import annotations

import matplotlib

# Before anything imports pyplot: reports are rendered off-screen, in servers and CI.
matplotlib.use("Agg")

import os  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402


def write_report(html: str, path) -> Path:
    """Write a report atomically: a temporary file in the same folder, fsynced, then renamed.

    A reader (a browser, a web server) sees the old file or the new one, never half of one.
    Returns the path written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(html.encode("utf-8"))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


__all__ = ["write_report"]
