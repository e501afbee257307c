"""The calibration's tasks: each one logical step, a thin call into calibration.method.

Tasks take references (the store's home, trial ids, the run id) and small frozen results of the
step before; the trial data are read from the store inside the task. A trial read once in a
flow run is kept in memory for the rest of that run (:func:`trial_scope`), so the swing fit and
the validation do not re-read the 3.6 M-sample out-and-back run the back-stepping read.

Each step records its inputs and outputs in the calibration run (``Store.record_run_step``)
under the names and values of :meth:`calibration.method.CalibrationResult.to_record`:
``sphere_fit``, ``backstep``, ``swing_fit``, ``validation``, ``gates``, ``coefficients`` — and,
with the full model (issue 8), of :meth:`calibration.method.BothResult.to_record`: ``full_fit``
and ``choose_model``.
A step the data cannot support records ``{"error": ...}`` and raises its CalibrationError.

Prefect settings common to every task: no result persistence and no input hashing
(``persist_result=False``, ``cache_policy=NONE``: results hold coefficients, not arrays, but
nothing here needs caching), retries with backoff for transient storage errors only.

May import: calibration, storage, prefect, the standard library.
"""

from __future__ import annotations

import contextlib
import threading
import time
from dataclasses import dataclass

from pipelines import _env  # noqa: F401  (Prefect's environment before prefect)

from prefect import get_run_logger, task
from prefect.cache_policies import NONE
from prefect.context import get_run_context

from calibration.backstep import BackstepResult
from calibration.coefficients import AXIS_ALIGNED, CoefficientSet
from calibration.errors import CalibrationError
from calibration.gates import GateResult, evaluate_gates
from calibration.method import (FULL_MODEL, CalibrationSettings, FullStep, ModelChoice, SphereStep, choose_model,
                                coefficient_document, full_quality_section, quality_section, run_backstep_step,
                                run_full_step, run_sphere_step, run_swing_step)
from calibration.reference import ReferenceField
from calibration.swing import SwingFit
from calibration.trial import TrialData
from calibration.validation import ValidationMetrics, validate
from pipelines.retry import RETRY_DELAYS_S, retry_condition
from pipelines.runs import resolve_trials
from storage.store import Store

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


# --------------------------------------------------------------------------------------------
# Trials read once per flow run

_TRIALS: dict[tuple, object] = {}
_TRIALS_LOCK = threading.Lock()


def _flow_run_key() -> str:
    """The id of the flow run the caller is in ('-' outside any run)."""
    try:
        ctx = get_run_context()
    except Exception:  # a plain call outside Prefect: nothing is shared
        return "-"
    task_run = getattr(ctx, "task_run", None)
    if task_run is not None:
        return str(task_run.flow_run_id)
    flow_run = getattr(ctx, "flow_run", None)
    return str(flow_run.id) if flow_run is not None else "-"


def load_trial(home: str, trial_id: str) -> TrialData:
    """The trial from the store, read once per flow run (see :func:`trial_scope`)."""
    key = (_flow_run_key(), str(home), trial_id)
    with _TRIALS_LOCK:
        found = _TRIALS.get(key)
    if found is None:
        found = open_store(home).load_trial(trial_id)
        with _TRIALS_LOCK:
            _TRIALS[key] = found
    return found


def _remember(home: str, name: tuple, value) -> None:
    with _TRIALS_LOCK:
        _TRIALS[(_flow_run_key(), str(home)) + name] = value


def _recall(home: str, name: tuple):
    with _TRIALS_LOCK:
        return _TRIALS.get((_flow_run_key(), str(home)) + name)


@contextlib.contextmanager
def trial_scope():
    """Within a flow: free the trials the flow run's tasks read when the run ends."""
    run_key = _flow_run_key()
    try:
        yield
    finally:
        with _TRIALS_LOCK:
            for key in [k for k in _TRIALS if k[0] == run_key]:
                del _TRIALS[key]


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
    open_store(home).record_run_step(run_id, step, inputs, {"error": str(error), "error_type": type(error).__name__},
                                     duration_s)


def _settings_dict(settings: CalibrationSettings) -> dict:
    return settings.to_dict()


@dataclass(frozen=True)
class BackstepSummary:
    """What later steps need of the back-stepping: the mid-run reference and the result."""

    reference: ReferenceField
    result: BackstepResult


# --------------------------------------------------------------------------------------------
# The tasks


@task(name="resolve_trials", **TASK_OPTIONS)
def resolve_trials_task(home: str, vehicle_id: str, calibration: str | None = None, out_and_back: str | None = None,
                        validation: str | None = None) -> dict[str, str]:
    """The trials to use (:func:`pipelines.runs.resolve_trials`)."""
    chosen = resolve_trials(open_store(home), vehicle_id, calibration, out_and_back, validation)
    get_run_logger().info("trials: %s", ", ".join(f"{k}={v}" for k, v in chosen.items()))
    return chosen


@task(name="start_run", **TASK_OPTIONS)
def start_run_task(home: str, vehicle_id: str, trials: dict, key: str, parameters: dict,
                   run_id: str | None = None) -> dict:
    """The version these inputs made before (``{"previous": document}``), else the run to record
    into (``{"run_id": ...}``): the one given, or a new one. Re-running on the same inputs adds
    nothing."""
    store = open_store(home)
    found = store.find_version_by_input_key(vehicle_id, key)
    if found is not None:
        if run_id is not None:  # a run created for a request that turned out to be a repeat
            store.finish_run(run_id, "succeeded", metrics={"reused_version": found["version"]}, gates=[],
                             version=found["version"])
        return {"previous": found}
    if run_id is None:
        run_id = store.create_run(vehicle_id, inputs={"trials": trials}, parameters=parameters)
    else:  # created by the API for this process: ours now, and its lease renewed while we live
        store.claim_run(run_id)
    get_run_logger().info("calibration run %s for %s", run_id, vehicle_id)
    return {"run_id": run_id}


@task(name="sphere_fit", **TASK_OPTIONS)
def sphere_fit_task(home: str, run_id: str, trial_id: str, settings: CalibrationSettings) -> SphereStep:
    """Step 1: the spherical fit on the spin test (SPEC §4)."""
    inputs = {"trial_id": trial_id, "min_excitation": settings.min_excitation}
    with timed_step("sphere_fit", f"spin test {trial_id}") as clock:
        spin = load_trial(home, trial_id)
        try:
            step = run_sphere_step(spin, settings)
        except CalibrationError as e:
            record_refusal(home, run_id, "sphere_fit", inputs, e, _elapsed(clock))
            raise
        open_store(home).record_run_step(run_id, "sphere_fit", dict(inputs, n_samples=spin.n_samples),
                                         step.to_dict(), _elapsed(clock))
    return step


@task(name="backstep", **TASK_OPTIONS)
def backstep_task(home: str, run_id: str, trial_id: str, bias: tuple, scale: tuple,
                  settings: CalibrationSettings) -> BackstepSummary:
    """Step 2: back-stepping on the out-and-back run until the return-leg step is within the
    tolerance (SPEC §6); every pass is recorded."""
    inputs = {"trial_id": trial_id, "bias": list(bias), "scale": list(scale), "tolerance_nT": settings.tolerance_nT,
              "max_passes": settings.max_passes}
    with timed_step("backstep", f"out-and-back {trial_id}, tolerance {settings.tolerance_nT:g} nT") as clock:
        run = load_trial(home, trial_id)
        try:
            step = run_backstep_step(run, bias, scale, settings)
        except CalibrationError as e:
            record_refusal(home, run_id, "backstep", inputs, e, _elapsed(clock))
            raise
        _remember(home, ("track", trial_id), step.track)
        store = open_store(home)
        record = step.to_dict()
        store.record_backstep_passes(run_id, record["result"]["passes"])
        store.record_run_step(run_id, "backstep", dict(inputs, n_samples=run.n_samples), record, _elapsed(clock))
        result = step.result
        for p in result.passes:  # one line per pass: the return-leg step it left [nT]
            get_run_logger().info("backstep: pass %d: step %.1f nT%s", p.index, p.step_nT,
                                  " (starting coefficients)" if p.index == 0 else "")
        get_run_logger().info("backstep: %d pass(es), final step %.1f nT, %s", len(result.passes) - 1,
                              result.final_step_nT, "converged" if result.converged else "NOT converged")
    return BackstepSummary(step.reference, step.result)


@task(name="swing_fit", **TASK_OPTIONS)
def swing_task(home: str, run_id: str, trial_id: str, bias: tuple, scale: tuple,
               settings: CalibrationSettings) -> SwingFit:
    """Step 3: the swinging fit of the heading error against GPS course (SPEC §7)."""
    inputs = {"trial_id": trial_id, "bias": list(bias), "scale": list(scale), "gps_delay_s": settings.gps_delay_s,
              "estimate_gps_delay": settings.estimate_gps_delay}
    with timed_step("swing_fit", f"surface running of {trial_id}") as clock:
        trial = load_trial(home, trial_id)
        try:
            swing = run_swing_step(trial, bias, scale, settings)
        except CalibrationError as e:
            record_refusal(home, run_id, "swing_fit", inputs, e, _elapsed(clock))
            raise
        open_store(home).record_run_step(run_id, "swing_fit", inputs, swing.to_dict(), _elapsed(clock))
    return swing


def coefficients_of(backstep: BackstepSummary, swing: SwingFit) -> CoefficientSet:
    return CoefficientSet(backstep.result.bias, backstep.result.scale, swing.terms, AXIS_ALIGNED, None,
                          swing.gps_delay_s)


@task(name="validation", **TASK_OPTIONS)
def validate_task(home: str, run_id: str, trial_id: str, out_and_back_id: str, coefficients: CoefficientSet
                  ) -> ValidationMetrics:
    """Step 4: the final coefficients on the validation trial, or on the out-and-back run's own
    surface segments when there is none (SPEC §8)."""
    separate = trial_id != out_and_back_id
    inputs = {"trial_id": trial_id, "separate": separate, "coefficients": coefficients.to_document_fields()}
    with timed_step("validation", f"{'validation trial' if separate else 'out-and-back run itself'} {trial_id}") as clock:
        trial = load_trial(home, trial_id)
        track = None if separate else _recall(home, ("track", trial_id))
        try:
            metrics = validate(trial, coefficients, track)
        except CalibrationError as e:
            record_refusal(home, run_id, "validation", inputs, e, _elapsed(clock))
            raise
        open_store(home).record_run_step(run_id, "validation", inputs, metrics.to_dict(), _elapsed(clock))
    return metrics


@task(name="gates", **TASK_OPTIONS)
def gates_task(home: str, run_id: str, sphere: SphereStep, backstep: BackstepSummary, swing: SwingFit,
               validation: ValidationMetrics | None, validation_is_separate: bool,
               settings: CalibrationSettings) -> tuple[GateResult, ...]:
    """The quality gates (pass/fail with reasons) deciding whether the version is served."""
    with timed_step("gates") as clock:
        gates = tuple(evaluate_gates(sphere=sphere.fit, backstep=backstep.result, swing=swing, validation=validation,
                                     validation_is_separate=validation_is_separate, settings=settings.gates))
        open_store(home).record_run_step(run_id, "gates", {"settings": _settings_dict(settings)["gates"]},
                                         [g.to_dict() for g in gates], _elapsed(clock))
    failed = [g for g in gates if not g.passed]
    logger = get_run_logger()
    if failed:
        logger.warning("gates: %d of %d failed: %s", len(failed), len(gates), "; ".join(f"{g.name}: {g.reason}" for g in failed))
    else:
        logger.info("gates: all %d passed", len(gates))
    return gates


@task(name="full_fit", **TASK_OPTIONS)
def full_fit_task(home: str, run_id: str, calibration_id: str, out_and_back_id: str, target_id: str,
                  settings: CalibrationSettings) -> FullStep:
    """The ``full`` model (issue 8): the joint fit of W and the biases on the spin test and the
    out-and-back run, its validation and its gates. The fit decimates the trials itself and
    reuses the back-stepping's IGRF track; a refusal is recorded and raised."""
    separate = target_id != out_and_back_id
    inputs = {"calibration": calibration_id, "out_and_back": out_and_back_id, "validation": target_id,
              "separate": separate}
    with timed_step("full_fit", f"spin test {calibration_id} and out-and-back {out_and_back_id}") as clock:
        spin = load_trial(home, calibration_id)
        run = load_trial(home, out_and_back_id)
        validation = load_trial(home, target_id) if separate else None
        try:
            step = run_full_step(spin, run, validation, track=_recall(home, ("track", out_and_back_id)),
                                 settings=settings)
        except CalibrationError as e:
            record_refusal(home, run_id, "full_fit", inputs, e, _elapsed(clock))
            raise
        open_store(home).record_run_step(run_id, "full_fit", inputs, step.to_dict(), _elapsed(clock))
        failed = [g.name for g in step.gates if not g.passed]
        get_run_logger().info("full_fit: %s after %d evaluations, validation heading RMS %.2f deg, gates %s",
                              "converged" if step.fit.converged else "NOT converged", step.fit.nfev,
                              step.validation.heading_rms_deg, "all passed" if not failed else "failed: " + ", ".join(failed))
    return step


@task(name="choose_model", **TASK_OPTIONS)
def choose_model_task(home: str, run_id: str, target_id: str, out_and_back_id: str, paper_coefficients: CoefficientSet,
                      paper_validation: ValidationMetrics | None, paper_gates: tuple[GateResult, ...],
                      full: FullStep | None, full_error: str | None, models: str) -> ModelChoice:
    """The model to publish (:func:`calibration.method.choose_model`), recorded with its reason."""
    separate = target_id != out_and_back_id
    inputs = {"models": models, "validation": target_id, "separate": separate}
    with timed_step("choose_model") as clock:
        target = load_trial(home, target_id) if full is not None else None
        track = None if separate else _recall(home, ("track", target_id))
        choice = choose_model(paper_coefficients=paper_coefficients, paper_validation=paper_validation,
                              paper_gates=paper_gates, full=full, full_error=full_error, validation_target=target,
                              track=track, models=models)
        open_store(home).record_run_step(run_id, "choose_model", inputs, choice.to_dict(), _elapsed(clock))
    get_run_logger().info("choose_model: %s — %s", choice.chosen, choice.reason)
    return choice


@task(name="store_version", **TASK_OPTIONS)
def store_version_task(home: str, run_id: str, vehicle_id: str, trials: dict, input_key: str,
                       sphere: SphereStep, backstep: BackstepSummary, swing: SwingFit,
                       validation: ValidationMetrics | None, gates: tuple[GateResult, ...],
                       full: FullStep | None = None, choice: ModelChoice | None = None) -> dict:
    """A new coefficient version of the chosen model (the paper's without a ``choice``):
    published if every one of that model's gates passed, else rejected with the failed gates'
    reasons; the run is finished with its outcome."""
    with timed_step("coefficients") as clock:
        if choice is not None and choice.chosen == FULL_MODEL:
            coefficients, gates = full.coefficients, full.gates
            quality = full_quality_section(full)
        else:
            coefficients = coefficients_of(backstep, swing)
            quality = quality_section(sphere, backstep, swing, validation, gates)
        if choice is not None:
            quality["model_choice"] = choice.to_dict()
        document = coefficient_document(vehicle_id=vehicle_id, coefficients=coefficients, reference=backstep.reference,
                                        quality=quality, trials=trials,
                                        raw_units=fitted_units(open_store(home), trials))
        document["run_id"] = run_id
        document["level"] = "swing"  # issue 17: the whole method (spin test, back-stepping, swing)
        document["sensor_id"] = sensor_of_trials(open_store(home), trials)  # issue 17: one set per magnetometer
        passed = all(g.passed for g in gates)
        reasons = [f"{g.name}: {g.reason}" for g in gates if not g.passed]
        store = open_store(home)
        store.record_run_step(run_id, "coefficients", {"trials": trials}, coefficients.to_document_fields(),
                              _elapsed(clock))
        status, comparison = "rejected", None
        if passed:  # issue 17: the champion in service must not be better
            status, comparison = publication_status(home, vehicle_id, document, coefficients, trials)
            if comparison is not None:
                document["quality"]["champion_comparison"] = comparison
                if status == "candidate":
                    reasons = [f"champion_challenger: {comparison['summary']}"]
        stored = store.add_version(vehicle_id, document, status=status, run_id=run_id, input_key=input_key,
                                   reasons=reasons, comparison=comparison)
        store.finish_run(run_id, "succeeded" if passed else "rejected", metrics=quality,
                         gates=[g.to_dict() for g in gates], version=stored["version"])
    get_run_logger().info("version %s of %s stored as %s", stored["version"], vehicle_id, stored["status"])
    return {"vehicle_id": vehicle_id, "run_id": run_id, "version": stored["version"], "status": stored["status"],
            "reasons": reasons, "document": stored, "reused": False, "model": coefficients.model,
            "passes": [p.to_dict() for p in backstep.result.passes]}


def publication_status(home: str, vehicle_id: str, document: dict, coefficients: CoefficientSet,
                       trials: dict) -> tuple[str, dict | None]:
    """'published' or 'candidate' for a version that passed its gates, with the champion /
    challenger comparison (:func:`pipelines.publication.champion_challenger`)."""
    from pipelines.publication import champion_challenger
    from pipelines.settings import get_settings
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
                       error: str) -> dict:
    """A refused step ends the run as rejected: a rejected version without coefficients (so a
    re-run on the same inputs finds it and the history shows why); nothing is published and the
    vehicle keeps its last published version."""
    reason = f"{step}: {error}"
    document = {"vehicle_id": vehicle_id, "model": None, "trials": dict(trials), "run_id": run_id,
                "quality": {"gates_passed": False, "failed_step": step, "error": error,
                            "gates": [{"name": step, "passed": False, "value": None, "threshold": None,
                                       "reason": error}]}}
    store = open_store(home)
    stored = store.add_version(vehicle_id, document, status="rejected", run_id=run_id, input_key=input_key,
                               reasons=[reason])
    store.finish_run(run_id, "rejected", metrics={"failed_step": step}, gates=document["quality"]["gates"],
                     error=reason, version=stored["version"])
    get_run_logger().warning("run %s rejected at %s: %s", run_id, step, error)
    return {"vehicle_id": vehicle_id, "run_id": run_id, "version": stored["version"], "status": "rejected",
            "reasons": [reason], "document": stored, "reused": False}


def sensor_of_trials(store: Store, trials: dict) -> str:
    """The magnetometer the trials come from (:func:`storage.sensors.sensor_of_trials`)."""
    from storage.sensors import sensor_of_trials as one_sensor
    return one_sensor(store, trials)


def fitted_units(store: Store, trials: dict) -> str:
    """The units the fit worked in — ``nT`` for trials in physical units, else their counts —
    which the coefficient document records as ``raw_units``."""
    from storage.units import check_trial_units
    return check_trial_units({kind: store.get_trial(trial_id) for kind, trial_id in trials.items()})


def home_str(home) -> str:
    from storage.paths import resolve_home
    return str(resolve_home(home))


__all__ = ["TASK_OPTIONS", "load_trial", "trial_scope", "resolve_trials_task", "sphere_fit_task",
           "backstep_task", "swing_task", "validate_task", "gates_task", "full_fit_task", "choose_model_task", "store_version_task", "store_refusal_task",
           "BackstepSummary", "coefficients_of", "home_str", "open_store", "start_run_task"]
