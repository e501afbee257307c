"""The calibration's tasks: each step of :data:`calibration.method.STEPS` as one recording task.

The flow loads the trials once (:func:`load_trials_task`) and hands the method's state from one
step task to the next as task results: each :func:`run_step_task` runs one
:class:`calibration.method.Step` on the state the one before returned and records the step's
inputs and outputs in the calibration run (``Store.runs.record_step``) under its name —
``sphere_fit``, ``backstep``, ``swing_fit``, ``validation``, ``gates``, ``full_fit``,
``choose_model`` — then :func:`store_version_task` stores the version (``coefficients``).
A step the data cannot support records ``{"error": ...}`` and raises its CalibrationError.

Prefect settings common to every task: no result persistence and no input hashing
(``persist_result=False``, ``cache_policy=NONE``: the state holds the trials' arrays, which
must neither be hashed nor written), retries with backoff for transient storage errors only.

May import: calibration, storage, prefect, the standard library.
"""

from __future__ import annotations

import contextlib
import time

from calibration import record as R
from config.settings import get_settings
from pipelines import _env  # noqa: F401  (Prefect's environment before prefect)

from prefect import get_run_logger, task
from prefect.cache_policies import NONE

from calibration.coefficients import CoefficientSet
from calibration.errors import CalibrationError
from calibration.gates import GateResult, failed_gate_reasons
from calibration.method import (CalibrationSettings, MethodSettings, MethodState, MethodTrials, SphereStep, Step,
                                run_sphere_step)
from calibration.reasons import Reason, ReasonCode
from calibration.record import record_json
from calibration.trial import TrialData
from pipelines.publication import champion_challenger
from pipelines.retry import RETRY_DELAYS_S, retry_condition
from pipelines.runs import RunInputs
from storage.errors import StoreError
from storage.paths import resolve_home
from storage.repositories.runs import RunOutcome
from storage.sensors import sensor_of_trials as one_sensor, vehicle_sensor
from storage.store import Store
from storage.units import check_trial_units

#: Keyword arguments of every task.
TASK_OPTIONS = dict(retries=len(RETRY_DELAYS_S), retry_delay_seconds=RETRY_DELAYS_S, retry_condition_fn=retry_condition,
                    persist_result=False, cache_policy=NONE)


# --------------------------------------------------------------------------------------------
# The store, opened (and tidied after crashes) once per process and home

_STORES: dict[str, Store] = {}


def open_store(home: str) -> Store:
    """``Store.open(home)`` once per process: the recovery scan on open costs ~40 ms, and a
    Store holds no connection, so one object serves every task of every run."""
    store = _STORES.get(str(home))
    if store is None:
        store = _STORES[str(home)] = Store.open(home)
    return store


def load_trial(home: str, trial_id: str) -> TrialData:
    """The trial from the store."""
    return open_store(home).trials.load(trial_id)


# --------------------------------------------------------------------------------------------
# Step bookkeeping


@contextlib.contextmanager
def timed_step(name: str, detail: str = ""):
    """Log a step's start and its duration; yields a dict whose 'duration_s' is set on exit."""
    logger = get_run_logger()
    logger.info("%s: started%s", name, f" ({detail})" if detail else "")
    clock = {"t0": time.perf_counter(), "duration_s": None}
    try:
        yield clock
    except CalibrationError as e:
        logger.warning("%s: refused after %.2f s: %s", name, time.perf_counter() - clock["t0"], e)
        raise
    clock["duration_s"] = time.perf_counter() - clock["t0"]
    logger.info("%s: done in %.2f s", name, clock["duration_s"])


def _elapsed(clock) -> float:
    return time.perf_counter() - clock["t0"]


def record_refusal(home: str, run_id: str, step: str, inputs: dict, error: BaseException, duration_s: float) -> None:
    open_store(home).runs.record_step(run_id, step, inputs, {"error": str(error), "error_type": type(error).__name__},
                                     duration_s)


# --------------------------------------------------------------------------------------------
# The tasks


@task(name="resolve_trials", **TASK_OPTIONS)
def resolve_trials_task(home: str, vehicle_id: str, calibration: str | None = None, out_and_back: str | None = None,
                        validation: str | None = None, tolerance_nT: float | None = None) -> RunInputs:
    """The run's inputs: its trials (:func:`pipelines.runs.resolve_trials`), settings and models."""
    inputs = RunInputs.resolve(open_store(home), vehicle_id, calibration, out_and_back, validation, tolerance_nT)
    get_run_logger().info("trials: %s", ", ".join(f"{k}={v}" for k, v in inputs.trials.items()))
    return inputs


@task(name="start_run", **TASK_OPTIONS)
def start_run_task(home: str, vehicle_id: str, trials: dict, key: str, parameters: dict,
                   run_id: str | None = None) -> dict:
    """The version these inputs made before (``{"previous": document}``), else the run to record
    into (``{"run_id": ...}``): the one given, or a new one. Re-running on the same inputs adds
    nothing."""
    store = open_store(home)
    with store.session():  # one catalog connection for the look-up and the new run
        found = store.versions.find_by_input_key(vehicle_id, key)
        if found is not None:
            if run_id is not None:  # a run created for a request that turned out to be a repeat
                store.runs.finish(run_id, "succeeded", metrics={"reused_version": found["version"]}, gates=[],
                                 version=found["version"])
            return {"previous": found}
        if run_id is None:
            run_id = store.runs.create(vehicle_id, inputs={"trials": trials}, parameters=parameters)
        else:  # created by the API for this process: ours now, and its lease renewed while we live
            store.runs.claim(run_id)
    get_run_logger().info("calibration run %s for %s", run_id, vehicle_id)
    return {"run_id": run_id}


@task(name="load_trials", **TASK_OPTIONS)
def load_trials_task(home: str, trials: dict) -> MethodState:
    """The run's trials read from the store once: the state the first step starts from."""
    loaded = open_store(home).trials.load_set(trials)
    return MethodState(MethodTrials(loaded["calibration"], loaded["out_and_back"], loaded.get("validation")))


@task(name="step", **TASK_OPTIONS)
def run_step_task(home: str, run_id: str, step: Step, state: MethodState, settings: MethodSettings) -> MethodState:
    """One step of the method on the state the step before returned; its inputs and outputs are
    recorded under its name (a refusal as ``{"error", "error_type"}``) and it logs what it found."""
    inputs = record_json(step.inputs(state, settings))
    with timed_step(step.name, _STEP_DETAILS.get(step.name, _no_detail)(state, settings)) as clock:
        try:
            state = step.run(state, settings)
        except CalibrationError as e:
            record_refusal(home, run_id, step.name, inputs, e, _elapsed(clock))
            raise
        outputs = record_json(step.outputs(state))
        store = open_store(home)
        with store.session():  # the passes and the step: one catalog connection
            if step.name == "backstep":
                store.runs.record_backstep_passes(run_id, outputs["result"]["passes"])
            store.runs.record_step(run_id, step.name, inputs, outputs, _elapsed(clock))
    _STEP_LOGS.get(step.name, _no_log)(state)
    return state


def _no_detail(state: MethodState, settings: MethodSettings) -> str:
    return ""


def _no_log(state: MethodState) -> None:
    pass


_STEP_DETAILS = {
    "sphere_fit": lambda s, _: f"spin test {s.trials.calibration.trial_id}",
    "backstep": lambda s, c: f"out-and-back {s.trials.out_and_back.trial_id}, tolerance {c.calibration.tolerance_nT:g} nT",
    "swing_fit": lambda s, _: f"surface running of {s.trials.out_and_back.trial_id}",
    "validation": lambda s, _: (f"{'validation trial' if s.trials.validation_is_separate else 'out-and-back run itself'} "
                                f"{s.trials.validation_target.trial_id}"),
    "full_fit": lambda s, _: f"spin test {s.trials.calibration.trial_id} and out-and-back {s.trials.out_and_back.trial_id}",
}


def _log_backstep(state: MethodState) -> None:
    result, logger = state.backstep.result, get_run_logger()
    for p in result.passes:  # one line per pass: the return-leg step it left [nT]
        logger.info("backstep: pass %d: step %.1f nT%s", p.index, p.step_nT, " (starting coefficients)" if p.index == 0 else "")
    logger.info("backstep: %d pass(es), final step %.1f nT, %s", len(result.passes) - 1, result.final_step_nT,
                "converged" if result.converged else "NOT converged")


def _log_gates(state: MethodState) -> None:
    failed, logger = [g for g in state.gates if not g.passed], get_run_logger()
    if failed:
        logger.warning("gates: %d of %d failed: %s", len(failed), len(state.gates),
                       "; ".join(f"{g.name}: {g.message}" for g in failed))
    else:
        logger.info("gates: all %d passed", len(state.gates))


def _log_full_fit(state: MethodState) -> None:
    step = state.full
    if step is None:
        get_run_logger().warning("full_fit: refused: %s", state.full_error)
        return
    failed = [g.name for g in step.gates if not g.passed]
    get_run_logger().info("full_fit: %s after %d evaluations, validation heading RMS %.2f deg, gates %s",
                          "converged" if step.fit.converged else "NOT converged", step.fit.nfev,
                          step.validation.heading_rms_deg, "all passed" if not failed else "failed: " + ", ".join(failed))


def _log_choice(state: MethodState) -> None:
    get_run_logger().info("choose_model: %s — %s", state.choice.chosen, state.choice.reason)


_STEP_LOGS = {"backstep": _log_backstep, "gates": _log_gates, "full_fit": _log_full_fit, "choose_model": _log_choice}


@task(name="store_version", **TASK_OPTIONS)
def store_version_task(home: str, run_id: str, vehicle_id: str, trials: dict, input_key: str,
                       state: MethodState) -> dict:
    """A new coefficient version of the chosen model (:class:`calibration.method.BothResult`):
    published if every one of that model's gates passed, else rejected with the failed gates'
    reasons; the run is finished with its outcome."""
    # The document's units and sensor read on the same connection as the decision (nested: one session).
    with timed_step("coefficients") as clock, open_store(home).session():
        result = state.both_result()
        coefficients, gates = result.coefficients, result.gates
        document = result.document(vehicle_id=vehicle_id, trials=trials,
                                   raw_units=fitted_units(open_store(home), trials))
        document["run_id"] = run_id
        document["level"] = "swing"  # issue 17: the whole method (spin test, back-stepping, swing)
        document["sensor_id"] = sensor_of_trials(open_store(home), trials, vehicle_id)  # issue 17: one set per magnetometer
        stored, reasons = store_new_version(home, run_id, vehicle_id, document, coefficients, gates, trials,
                                            input_key, _elapsed(clock))
    get_run_logger().info("version %s of %s stored as %s", stored["version"], vehicle_id, stored["status"])
    return {"vehicle_id": vehicle_id, "run_id": run_id, "version": stored["version"], "status": stored["status"],
            "reasons": reasons, "document": stored, "reused": False, "model": coefficients.model,
            "passes": [p.to_dict() for p in state.backstep.result.passes]}


def store_new_version(home: str, run_id: str, vehicle_id: str, document: dict, coefficients: CoefficientSet,
                      gates, trials: dict, input_key: str, duration_s: float) -> tuple[dict, list[dict]]:
    """Record the ``coefficients`` step, decide the new version's status and store it, then
    finish the run — the one publication decision of every level (swing, backstep, spin).

    Rejected when a gate failed (the failed gates' reasons); else the champion/challenger
    comparison decides 'published' or 'candidate' (issue 17), and the store re-checks inside
    its transaction that the champion compared with is still the one in service
    (:func:`compared_with`). Returns the stored version and its reasons."""
    passed = all(g.passed for g in gates)
    reasons = [r.to_dict() for r in failed_gate_reasons(gates)]
    store = open_store(home)
    with store.session():  # one catalog connection for the decision's reads and writes, at every level
        store.runs.record_step(run_id, "coefficients", {"trials": trials}, coefficients.to_document_fields(),
                               duration_s)
        status, comparison = "rejected", None
        if passed:  # issue 17: the champion in service must not be better
            status, comparison = publication_status(home, vehicle_id, document, coefficients, trials)
            if comparison is not None:
                document["quality"]["champion_comparison"] = comparison
                if status == "candidate":
                    reasons = [champion_challenger_reason(comparison).to_dict()]
        # The run's outcome is committed with its version (issue 25 item 5): a crash leaves both or neither.
        outcome = RunOutcome(run_id, "succeeded" if passed else "rejected", metrics=run_metrics(document["quality"]),
                             gates=[g.to_dict() for g in gates])
        stored = store.versions.add(vehicle_id, document, status=status, run_id=run_id, input_key=input_key,
                                    reasons=reasons, comparison=comparison, finishes=outcome,
                                    **compared_with(status, comparison))
    return stored, reasons


def publication_status(home: str, vehicle_id: str, document: dict, coefficients: CoefficientSet,
                       trials: dict) -> tuple[str, dict | None]:
    """'published' or 'candidate' for a version that passed its gates, with the champion /
    challenger comparison (:func:`pipelines.publication.champion_challenger`)."""
    settings = get_settings()
    status, comparison = champion_challenger(
        open_store(home), vehicle_id, document, coefficients, trials, lambda t: load_trial(home, t),
        tolerance_deg=settings.champion_tolerance_deg, tolerance_nT=settings.champion_tolerance_nt)
    if comparison is not None:
        (get_run_logger().warning if status == "candidate" else get_run_logger().info)(
            "champion/challenger: %s", comparison["summary"])
    return status, comparison


@task(name="store_refusal", **TASK_OPTIONS)
def store_refusal_task(home: str, run_id: str, vehicle_id: str, trials: dict, input_key: str, step: str,
                       error: str, refusal: Reason | None = None) -> dict:
    """A refused step ends the run as rejected: a rejected version without coefficients (so a
    re-run on the same inputs finds it and the history shows why); nothing is published and the
    vehicle keeps its last published version. ``refusal`` is the step's
    :meth:`CalibrationError.reason` (its code; ``calibration_refused`` when not given)."""
    reason = refusal or CalibrationError(error).reason(step)
    gate = GateResult(step, False, reason.value, reason.limit, error, reason.code)
    document = {"vehicle_id": vehicle_id, "model": None, "trials": dict(trials), "run_id": run_id,
                "quality": {"gates_passed": False, "failed_step": step, "error": error,
                            "gates": [gate.to_dict()]}}
    store = open_store(home)
    try:  # the refused version belongs to its trials' magnetometer (issue 17), when they name one
        document["sensor_id"] = sensor_of_trials(store, trials, vehicle_id)
    except StoreError:  # mixed sensors (the refusal itself), a trial gone: the unnamed sensor
        pass
    outcome = RunOutcome(run_id, "rejected", metrics={"failed_step": step}, gates=document["quality"]["gates"],
                         error=reason.message)
    stored = store.versions.add(vehicle_id, document, status="rejected", run_id=run_id, input_key=input_key,
                                reasons=[reason], finishes=outcome)
    get_run_logger().warning("run %s rejected at %s: %s", run_id, step, error)
    return {"vehicle_id": vehicle_id, "run_id": run_id, "version": stored["version"], "status": "rejected",
            "reasons": [reason.to_dict()], "document": stored, "reused": False}


def compared_with(status: str, comparison: dict | None) -> dict:
    """The ``champion_version`` argument of ``store.versions.add`` for a version that passed its
    gates: the champion the comparison was made against (None: there was none), so a version
    published meanwhile turns this one into a candidate (``champion_changed``) instead of being
    replaced on a stale comparison. Nothing for a rejected version."""
    if status == "rejected":
        return {}
    return {"champion_version": None if comparison is None else int(comparison["champion_version"])}


def run_metrics(quality: dict) -> dict:
    """A run's metrics: the document's quality without the champion/challenger comparison,
    which is the version's (its document and the catalog's version_comparisons), not the run's."""
    return {k: v for k, v in quality.items() if k != "champion_comparison"}


def champion_challenger_reason(comparison: dict) -> Reason:
    """Why a version that passed its gates is kept as a candidate (issue 17)."""
    return Reason(ReasonCode.CHAMPION_CHALLENGER, f"champion_challenger: {comparison['summary']}",
                  None, comparison.get("tolerance_deg"))


@task(name="sphere_fit", **TASK_OPTIONS)
def sphere_fit_task(home: str, run_id: str, trial_id: str, settings: CalibrationSettings) -> SphereStep:
    """The sphere fit alone on a spin test (the ``spin`` level, issue 17), recorded as the
    method's ``sphere_fit`` step (the same typed inputs and outputs, calibration.record)."""
    spin = load_trial(home, trial_id)
    inputs = record_json(R.SphereInputs(spin.trial_id, float(settings.min_excitation), int(spin.n_samples)))
    with timed_step("sphere_fit", f"spin test {trial_id}") as clock:
        try:
            step = run_sphere_step(spin, settings)
        except CalibrationError as e:
            record_refusal(home, run_id, "sphere_fit", inputs, e, _elapsed(clock))
            raise
        outputs = record_json(R.read_as(R.SphereOutputs, step.to_dict(), "sphere_fit"))
        open_store(home).runs.record_step(run_id, "sphere_fit", inputs, outputs, _elapsed(clock))
    return step


def sensor_of_trials(store: Store, trials: dict, vehicle_id: str | None = None) -> str:
    """The magnetometer the trials come from (:func:`storage.sensors.sensor_of_trials`); with
    ``vehicle_id``, an unnamed trial set of a vehicle whose published versions are all for one
    named magnetometer is that one's (:func:`storage.sensors.vehicle_sensor`)."""
    sensor = one_sensor(store, trials)
    if vehicle_id is None:
        return sensor
    return vehicle_sensor(sensor, store.versions.published_sensors(vehicle_id))


def fitted_units(store: Store, trials: dict) -> str:
    """The units the fit worked in — ``nT`` for trials in physical units, else their counts —
    which the coefficient document records as ``raw_units``."""
    return check_trial_units(store.trials.records(trials))


def home_str(home) -> str:
    return str(resolve_home(home))


__all__ = ["TASK_OPTIONS", "load_trial", "resolve_trials_task", "load_trials_task", "run_step_task",
           "store_version_task", "store_refusal_task", "home_str", "open_store", "start_run_task"]
