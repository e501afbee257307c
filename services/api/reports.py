"""HTML reports and their PNG figures (engineer role): a run, a vehicle's history, the fleet.

Rendering (matplotlib) is slow and CPU-bound, so handlers are plain ``def`` (the threadpool),
and a run's figures are kept in a small in-process cache once the run is finished.
"""

from __future__ import annotations

import importlib
import logging
import threading
from collections import OrderedDict
from typing import Annotated

from fastapi import APIRouter, Path
from fastapi.responses import HTMLResponse, Response

from fleet.report_sources import history_report_args, load_run_trials, run_report_sources
from services.api._common import AUTH, problems
from services.deps import Engineer, RunId, Store, VehicleId
from services.errors import Problem, ProblemCode

log = logging.getLogger("magcal.api")
router = APIRouter(tags=["reports"])

FigureName = Annotated[str, Path(pattern=r"^[a-z][a-z0-9_]{0,63}$", description="Figure name, e.g. convergence")]
_HTML = {200: {"content": {"text/html": {"schema": {"type": "string"}}}, "description": "The report page"}}
_PNG = {200: {"content": {"image/png": {"schema": {"type": "string", "format": "binary"}}},
              "description": "The figure"}}


def _reports(module: str, name: str):
    try:
        return getattr(importlib.import_module(f"reports.{module}"), name)
    except (ImportError, AttributeError) as e:
        log.warning("reports.%s.%s is not available: %s", module, name, e)
        raise Problem(503, "this report is not available on this server (the reports component is not "
                           "installed)", code=ProblemCode.COMPONENT_UNAVAILABLE) from None


_figure_cache: OrderedDict = OrderedDict()
_figure_lock = threading.Lock()


def _cached(key, finished: bool, make):
    """A rendering from the small LRU, or made (and kept once the run is finished)."""
    with _figure_lock:
        if key in _figure_cache:
            _figure_cache.move_to_end(key)
            return _figure_cache[key]
    value = make()
    if finished:
        with _figure_lock:
            _figure_cache[key] = value
            while len(_figure_cache) > 16:
                _figure_cache.popitem(last=False)
    return value


def _run_figures(store, run_id: str) -> dict[str, bytes]:
    s = run_report_sources(store, run_id, trials=False)  # the trials are read only to draw
    return _cached(("figures", run_id, s.run.get("finished_at")), s.finished,
                   lambda: _reports("run_report", "run_figures")(s.run, load_run_trials(store, s.run)[0]))


def _png(figures: dict, name: str, what: str) -> Response:
    if name not in figures:
        names = ", ".join(sorted(figures)) or "none"
        raise Problem(404, f"{what} has no figure {name!r} (it has: {names})", code=ProblemCode.FIGURE_NOT_FOUND,
                      value=name)
    return Response(figures[name], media_type="image/png", headers={"Cache-Control": "private, max-age=60"})


@router.get("/calibrations/{run_id}/report", response_class=HTMLResponse, responses={**_HTML,
            **problems(*AUTH, 404, 422, 503)}, summary="The run report (HTML)")
def run_report(run_id: RunId, _e: Engineer, store: Store):
    s = run_report_sources(store, run_id, trials=False)  # the trials are read only to draw
    render = _reports("run_report", "run_report_html")

    def make() -> str:
        trials, unreadable = load_run_trials(store, s.run)  # a damaged trial file is named in the report
        return render(s.run, trials, document=s.document, unreadable=unreadable)

    html = _cached(("html", run_id, s.run.get("finished_at"), (s.document or {}).get("status")), s.finished, make)
    return HTMLResponse(html)


@router.get("/calibrations/{run_id}/report/figures/{name}.png", response_class=Response,
            responses={**_PNG, **problems(*AUTH, 404, 422, 503)}, summary="One figure of the run report")
def run_report_figure(run_id: RunId, name: FigureName, _e: Engineer, store: Store):
    return _png(_run_figures(store, run_id), name, f"run {run_id}")


@router.get("/vehicles/{vehicle_id}/history/report", response_class=HTMLResponse,
            responses={**_HTML, **problems(*AUTH, 422, 503)}, summary="A vehicle's history report (HTML)")
def history_report(vehicle_id: VehicleId, _e: Engineer, store: Store):
    return HTMLResponse(_reports("history", "history_report_html")(*history_report_args(store, vehicle_id)))


@router.get("/vehicles/{vehicle_id}/history/report/figures/{name}.png", response_class=Response,
            responses={**_PNG, **problems(*AUTH, 404, 422, 503)}, summary="One figure of the history report")
def history_report_figure(vehicle_id: VehicleId, name: FigureName, _e: Engineer, store: Store):
    figures = _reports("history", "history_figures")(*history_report_args(store, vehicle_id))
    return _png(figures, name, f"the history of {vehicle_id}")


@router.get("/fleet/report", response_class=HTMLResponse, responses={**_HTML, **problems(*AUTH, 503)},
            summary="The fleet report (HTML)")
def fleet_report(_e: Engineer, store: Store):
    return HTMLResponse(_reports("fleet", "fleet_report_html")(store.fleet_summary()))


@router.get("/fleet/report/figures/{name}.png", response_class=Response,
            responses={**_PNG, **problems(*AUTH, 404, 422, 503)}, summary="One figure of the fleet report")
def fleet_report_figure(name: FigureName, _e: Engineer, store: Store):
    return _png(_reports("fleet", "fleet_figures")(store.fleet_summary()), name, "the fleet report")
