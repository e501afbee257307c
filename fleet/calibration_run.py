"""One calibration, whoever asks for it and at whatever level: the run service.

:meth:`CalibrationRun.run` is the one skeleton of every calibration — the CLI's, the API's, the
automatic processing's, a notebook's — at every level of :data:`calibration.levels.LEVEL_TABLE`:

1. resolve the inputs (:meth:`~CalibrationRun.plan`: the level, the trials, the settings, the
   input key — :class:`fleet.run_inputs.RunInputs`);
2. reuse the version these inputs made before, or start the run (:meth:`~CalibrationRun.start`);
3. load the trials once and run each step of the level on the state the step before returned,
   recording its typed inputs and outputs in the run (:meth:`~CalibrationRun.run_step`);
4. store the version — its gates, then the champion/challenger rule decide published, candidate
   or rejected — committed with the run's outcome (:meth:`~CalibrationRun.store_version`), or,
   when a step refused the data, a rejected version that says why (:meth:`~CalibrationRun.store_refusal`);
   an unexpected error marks the run failed and goes on up (:meth:`~CalibrationRun.fail`);
5. return one :class:`CalibrationOutcome`.

No Prefect here. The Prefect flow (:func:`pipelines.flows.calibrate`) passes ``stage``, which
wraps each of these stages as a task; without it each is a plain call.

May import: calibration, storage, fleet, config.settings, the standard library.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from calibration import record as R
from calibration.errors import CalibrationError
from calibration.gates import GateResult, failed_gate_reasons, failed_gate_records
from calibration.levels import Level, check_level
from calibration.method import MethodSettings, MethodState, MethodTrials, Step
from calibration.names import LevelName, TrialKind
from calibration.reasons import Reason, ReasonCode
from config.settings import get_settings
from fleet.publication import ComparisonTrial, champion_challenger
from fleet.run_inputs import RunInputs
from storage.errors import StoreError
from storage.repositories.runs import RunOutcome
from storage.sensors import sensor_of_trials as one_sensor, vehicle_sensor
from storage.store import Store
from storage.units import check_trial_units

#: The name of the last stage of a run, which stores the version (the run's ``coefficients`` step).
COEFFICIENTS_STEP = "coefficients"


@dataclass(frozen=True)
class CalibrationRequest:
    """What a caller asks for: a vehicle calibrated at a level, from these trials (None: the
    latest set; at level spin the newest spin test), with this back-stepping tolerance [nT]
    (None: MAGCAL_TOLERANCE_NT), recording into ``run_id`` when a run was already created for it
    (the API's "start a calibration" answers with the id before the run starts)."""

    vehicle_id: str
    level: LevelName = LevelName.SWING
    calibration_trial: str | None = None
    out_and_back_trial: str | None = None
    validation_trial: str | None = None
    tolerance_nT: float | None = None
    run_id: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "level", check_level(self.level))

    @property
    def trials(self) -> dict:
        """The trials named, by kind (None where not named)."""
        return {TrialKind.CALIBRATION.value: self.calibration_trial, TrialKind.OUT_AND_BACK.value: self.out_and_back_trial,
                TrialKind.VALIDATION.value: self.validation_trial}


@dataclass(frozen=True)
class CalibrationOutcome:
    """How a calibration ended: the version it stored (or the one these inputs had made before:
    ``reused``), its status ('published', 'candidate' or 'rejected') and why (``reasons``: the
    failed gates' or the refusal's, as :meth:`calibration.reasons.Reason.to_dict`), the stored
    document, the model chosen and the back-stepping passes."""

    vehicle_id: str
    run_id: str | None
    version: int
    status: str
    level: LevelName
    document: dict
    reasons: tuple[dict, ...] = ()
    reused: bool = False
    model: str | None = None
    passes: tuple[dict, ...] = field(default=())

    @property
    def published(self) -> bool:
        return self.status == "published"

    def to_dict(self) -> dict:
        """The outcome as JSON (the flow's result, the CLI's ``--json``)."""
        return {"vehicle_id": self.vehicle_id, "run_id": self.run_id, "version": self.version, "status": self.status,
                "level": self.level.value, "reasons": list(self.reasons), "document": self.document,
                "reused": self.reused, "model": self.model, "passes": list(self.passes)}

    @classmethod
    def of_version(cls, document: dict, level: LevelName, *, reused: bool = False) -> "CalibrationOutcome":
        """The outcome of a version read back from the store (made before, or by a submitted run):
        its reasons are its failed gates' (a refusal is a failed gate too)."""
        reasons = failed_gate_records((document.get("quality") or {}).get("gates"))
        return cls.of_stored(document, level, reasons=reasons, reused=reused)

    @classmethod
    def of_stored(cls, document: dict, level: LevelName, *, reasons=(), reused: bool = False,
                  passes=()) -> "CalibrationOutcome":
        """The outcome of a stored version (``document`` as the store returns it)."""
        return cls(document["vehicle_id"], document.get("run_id"), int(document["version"]), document["status"],
                   level, document, tuple(reasons), reused, document.get("model"), tuple(passes))


def comparison_trials(state: MethodState) -> tuple[ComparisonTrial, ...]:
    """The run's validation target as the champion/challenger comparison
    (:func:`fleet.publication.champion_challenger`) measures it, from what the run computed:
    with the course as logged (the swing fit's heading reference when the target is the run
    itself) and, after a full fit, with the course through the water its validation used (and
    that validation's heading reference); the run's IGRF track and attitude trigonometry, and
    the levelled field of each model its validations computed there.
    Nothing before the back-stepping (level spin: the comparison derives what it needs)."""
    if state.backstep is None:
        return ()
    t = state.trials
    track = t.validation_track
    as_logged = None if t.validation_is_separate or state.swing is None else state.swing.heading_ref
    # The models' levelled fields on the target's readings: the same whichever course they are measured against.
    fields = tuple((c, f) for c, f in ((state.coefficients, state.validation_field),
                                       (None if state.full is None else state.full.coefficients,
                                        None if state.full is None else state.full.validation_field))
                   if c is not None and f is not None)
    prepared = [ComparisonTrial(t.validation_target, None, track, t.validation_attitude, as_logged, fields)]
    if state.full is not None and state.full.validation_target is not None:
        fit = state.full.fit
        prepared.append(ComparisonTrial(state.full.validation_target, (fit.current_north_mps, fit.current_east_mps),
                                        track, t.validation_attitude, state.full.heading_ref, fields))
    return tuple(prepared)


def direct(name: str, function: Callable) -> Callable:
    """The ``stage`` of a run outside Prefect: each stage a plain call."""
    return function


class CalibrationRun:
    """The run service over one open store (see the module's notes).

    store : the :class:`storage.store.Store`, opened once by the caller
    log : where the run's progress lines go (the flow's run logger; by default the
        ``magcal.calibration`` logger)
    """

    def __init__(self, store: Store, log: logging.Logger | logging.LoggerAdapter | None = None):
        self.store = store
        self.log = log or logging.getLogger("magcal.calibration")

    # ----------------------------------------------------------------------------------------
    # The skeleton

    def run(self, request: CalibrationRequest, stage: Callable[[str, Callable], Callable] = direct
            ) -> CalibrationOutcome:
        """Calibrate as ``request`` asks: every stage of the module's notes, each called through
        ``stage(name, function)`` (:func:`direct` by default; the flow's wraps each as a task)."""
        started = time.perf_counter()
        inputs = stage("resolve_trials", self.plan)(request)
        begun = stage("start_run", self.start)(inputs, request.run_id)
        if isinstance(begun, CalibrationOutcome):
            return begun
        run_id, step_name = begun, "load_trials"
        try:
            state = stage("load_trials", self.load)(inputs)
            settings = inputs.method_settings()
            for step in inputs.level.steps(settings):
                step_name = step.name
                state = stage(step.name, self.run_step)(run_id, step, state, settings)
            step_name = COEFFICIENTS_STEP
            outcome = stage("store_version", self.store_version)(inputs, run_id, state)
        except CalibrationError as e:
            outcome = stage("store_refusal", self.store_refusal)(inputs, run_id, step_name, e)
        except BaseException as e:
            self.fail(run_id, step_name, e)
            raise
        self.log.info("calibrate %s (level %s): version %s %s in %.2f s", request.vehicle_id, inputs.level.name,
                      outcome.version, outcome.status, time.perf_counter() - started)
        return outcome

    # ----------------------------------------------------------------------------------------
    # The stages

    def plan(self, request: CalibrationRequest) -> RunInputs:
        """The run's inputs at the request's level (:meth:`fleet.run_inputs.RunInputs.resolve`)."""
        inputs = RunInputs.resolve(self.store, request.vehicle_id, request.level, request.trials, request.tolerance_nT)
        self.log.info("trials: %s", ", ".join(f"{k}={v}" for k, v in inputs.trials.items()))
        return inputs

    def start(self, inputs: RunInputs, run_id: str | None = None) -> str | CalibrationOutcome:
        """The version these inputs made before (a reused :class:`CalibrationOutcome`: nothing new
        is stored), else the id of the run to record into: ``run_id`` (created for this request,
        now this process's) or a new one."""
        store, vehicle_id = self.store, inputs.vehicle_id
        with store.session():  # one catalog connection for the look-up and the new run
            found = store.versions.find_by_input_key(vehicle_id, inputs.key)
            if found is not None:
                if run_id is not None:  # a run created for a request that turned out to be a repeat
                    store.runs.finish(run_id, "succeeded", metrics={"reused_version": found["version"]}, gates=[],
                                      version=found["version"])
                self.log.info("these inputs were calibrated before: version %s (%s); nothing new is stored",
                              found["version"], found["status"])
                return CalibrationOutcome.of_version(found, inputs.level.name, reused=True)
            if run_id is None:
                run_id = store.runs.create(vehicle_id, inputs={"trials": inputs.trials}, parameters=inputs.parameters())
            else:
                store.runs.claim(run_id)
        self.log.info("calibration run %s for %s", run_id, vehicle_id)
        return run_id

    def load(self, inputs: RunInputs) -> MethodState:
        """The run's trials read from the store once: the state the first step starts from."""
        loaded = self.store.trials.load_set(inputs.trials)
        trials = MethodTrials(loaded[TrialKind.CALIBRATION], loaded.get(TrialKind.OUT_AND_BACK),
                              loaded.get(TrialKind.VALIDATION))
        return MethodState(trials, inputs.method_settings())

    def run_step(self, run_id: str, step: Step, state: MethodState, settings: MethodSettings) -> MethodState:
        """One step of the level on the state the step before returned; its typed inputs and
        outputs are recorded under its name (a refusal as :class:`calibration.record.StepRefusal`)."""
        inputs = step.inputs(state, settings)
        with self._timed(step.name, _step_detail(step.name, state, settings)) as clock:
            try:
                state = step.run(state, settings)
            except CalibrationError as e:
                self.store.runs.record_step(run_id, R.StepRecord(
                    step.name, inputs, R.StepRefusal(str(e), type(e).__name__), duration_s=clock.elapsed_s))
                raise
            self.store.runs.record_step(run_id, R.StepRecord(step.name, inputs, step.outputs(state),
                                                             duration_s=clock.elapsed_s))
        _STEP_LOGS.get(step.name, _no_log)(self.log, state)
        return state

    def store_version(self, inputs: RunInputs, run_id: str, state: MethodState) -> CalibrationOutcome:
        """A new version of the level's result (:meth:`calibration.levels.Level.document`, built
        whole), decided and stored by :meth:`decide_and_store`."""
        level, vehicle_id, trials = inputs.level, inputs.vehicle_id, inputs.trials
        with self._timed(COEFFICIENTS_STEP) as clock, self.store.session():  # one connection for the whole decision
            made = level.result(state)
            document = level.document(state, vehicle_id=vehicle_id, trials=trials,
                                      raw_units=check_trial_units(self.store.trials.records(trials)),
                                      sensor_id=self.sensor_of(trials, vehicle_id), run_id=run_id)
            stored, reasons = self.decide_and_store(run_id, vehicle_id, document, made.coefficients, made.gates,
                                                    trials, inputs.key, clock.elapsed_s, loaded=state.trials,
                                                    prepared=comparison_trials(state))
        self.log.info("version %s of %s (level %s) stored as %s", stored["version"], vehicle_id, level.name,
                      stored["status"])
        passes = () if state.backstep is None else tuple(p.to_dict() for p in state.backstep.result.passes)
        return CalibrationOutcome.of_stored(stored, level.name, reasons=reasons, passes=passes)

    def decide_and_store(self, run_id: str, vehicle_id: str, document: dict, coefficients, gates, trials: dict,
                         input_key: str, duration_s: float, loaded: MethodTrials | None = None,
                         prepared: tuple[ComparisonTrial, ...] = ()) -> tuple[dict, list[dict]]:
        """The one publication decision of every level: record the run's ``coefficients`` step,
        then rejected when one of the ``gates`` failed; else the champion/challenger rule decides
        published or candidate (issue 17), and the store re-checks inside its transaction that
        the champion compared with is still the one in service (:func:`compared_with`). The run's
        outcome is committed with the version: a crash leaves both or neither. ``loaded``: the
        run's trials as it read them (the comparison reads no trial twice); ``prepared``: its
        validation target as it measured it (:func:`comparison_trials`). Returns the stored
        version and its reasons."""
        store = self.store
        with store.session():  # the decision's reads and writes on one catalog connection
            reasons = [r.to_dict() for r in failed_gate_reasons(gates)]
            store.runs.record_step(run_id, R.StepRecord(
                COEFFICIENTS_STEP, R.CoefficientsInputs(R.read_as(R.TrialIds, dict(trials), "trials")),
                R.read_as(R.CoefficientsRecord, coefficients.to_document_fields(), COEFFICIENTS_STEP),
                duration_s=duration_s))
            passed = all(g.passed for g in gates)
            status, comparison = "rejected", None
            if passed:  # issue 17: the champion in service must not be better
                status, comparison = self._publication_status(vehicle_id, document, coefficients, trials, loaded,
                                                              prepared)
                if comparison is not None:
                    document["quality"]["champion_comparison"] = comparison
                    if status == "candidate":
                        reasons = [champion_challenger_reason(comparison).to_dict()]
            finished = RunOutcome(run_id, "succeeded" if passed else "rejected",
                                  metrics=run_metrics(document["quality"]), gates=[g.to_dict() for g in gates])
            stored = store.versions.add(vehicle_id, document, status=status, run_id=run_id, input_key=input_key,
                                        reasons=reasons, comparison=comparison, finishes=finished,
                                        **compared_with(status, comparison))
        return stored, reasons

    def store_refusal(self, inputs: RunInputs, run_id: str, step: str, error: CalibrationError) -> CalibrationOutcome:
        """A refused step ends the run as rejected: a rejected version without coefficients (so a
        re-run on the same inputs finds it and the history shows why), the step's coded reason
        (:meth:`calibration.errors.CalibrationError.reason`); nothing is published and the
        vehicle keeps its last published version."""
        reason = error.reason(step)
        gate = GateResult(step, False, reason.value, reason.limit, str(error), reason.code)
        vehicle_id, trials = inputs.vehicle_id, inputs.trials
        try:  # the refused version belongs to its trials' magnetometer (issue 17), when they name one
            sensor_id = self.sensor_of(trials, vehicle_id)
        except StoreError:  # mixed sensors (the refusal itself), a trial gone: the unnamed sensor
            sensor_id = None
        document = {"vehicle_id": vehicle_id, "model": None, "trials": dict(trials), "run_id": run_id,
                    "level": inputs.level.name.value,
                    "quality": {"gates_passed": False, "failed_step": step, "error": str(error),
                                "gates": [gate.to_dict()]}}
        if sensor_id is not None:
            document["sensor_id"] = sensor_id
        finished = RunOutcome(run_id, "rejected", metrics={"failed_step": step}, gates=document["quality"]["gates"],
                              error=reason.message)
        stored = self.store.versions.add(vehicle_id, document, status="rejected", run_id=run_id,
                                         input_key=inputs.key, reasons=[reason], finishes=finished)
        self.log.warning("run %s rejected at %s: %s", run_id, step, error)
        return CalibrationOutcome.of_stored(stored, inputs.level.name, reasons=[reason.to_dict()])

    def fail(self, run_id: str, step: str, error: BaseException) -> None:
        """An unexpected error (not the data's fault): the run is 'failed', nothing is stored."""
        try:
            self.store.runs.finish(run_id, "failed", metrics={"failed_step": step}, gates=[],
                                   error=f"{step}: {type(error).__name__}: {error}")
        except Exception:  # the original error matters more than the bookkeeping
            self.log.warning("run %s could not be marked failed after %s at %s", run_id, type(error).__name__, step)

    # ----------------------------------------------------------------------------------------
    # What the stages share

    def sensor_of(self, trials: dict, vehicle_id: str) -> str:
        """The magnetometer the trials come from (:func:`storage.sensors.sensor_of_trials`); an
        unnamed set of a vehicle whose published versions are all for one named magnetometer
        is that one's (:func:`storage.sensors.vehicle_sensor`)."""
        return vehicle_sensor(one_sensor(self.store, trials), self.store.versions.published_sensors(vehicle_id))

    def _publication_status(self, vehicle_id: str, document: dict, coefficients, trials: dict,
                            loaded: MethodTrials | None = None, prepared: tuple[ComparisonTrial, ...] = ()
                            ) -> tuple[str, dict | None]:
        """'published' or 'candidate' for a version that passed its gates, with the champion /
        challenger comparison (:func:`fleet.publication.champion_challenger`), on the trials the
        run read (``loaded``) where it has them."""
        settings = get_settings()
        held = {t.trial_id: t for t in (loaded.calibration, loaded.out_and_back, loaded.validation)
                if t is not None} if loaded is not None else {}

        def load_trial(trial_id: str):
            return held[trial_id] if trial_id in held else self.store.trials.load(trial_id)

        status, comparison = champion_challenger(
            self.store, vehicle_id, document, coefficients, trials, load_trial,
            tolerance_deg=settings.champion_tolerance_deg, tolerance_nT=settings.champion_tolerance_nt,
            prepared=prepared)
        if comparison is not None:
            (self.log.warning if status == "candidate" else self.log.info)("champion/challenger: %s",
                                                                           comparison["summary"])
        return status, comparison

    @contextlib.contextmanager
    def _timed(self, name: str, detail: str = ""):
        """Log a stage's start and duration; yields a :class:`_Clock`."""
        self.log.info("%s: started%s", name, f" ({detail})" if detail else "")
        clock = _Clock(time.perf_counter())
        try:
            yield clock
        except CalibrationError as e:
            self.log.warning("%s: refused after %.2f s: %s", name, clock.elapsed_s, e)
            raise
        self.log.info("%s: done in %.2f s", name, clock.elapsed_s)


@dataclass
class _Clock:
    t0: float

    @property
    def elapsed_s(self) -> float:
        return time.perf_counter() - self.t0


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


# --------------------------------------------------------------------------------------------
# What each step says in the run's progress lines


def _step_detail(name: str, state: MethodState, settings: MethodSettings) -> str:
    t = state.trials
    if name == "sphere_fit":
        return f"spin test {t.calibration.trial_id}"
    if name == "backstep":
        return f"out-and-back {t.out_and_back.trial_id}, tolerance {settings.calibration.tolerance_nT:g} nT"
    if name == "swing_fit":
        return f"surface running of {t.out_and_back.trial_id}"
    if name == "validation":
        return (f"{'validation trial' if t.validation_is_separate else 'out-and-back run itself'} "
                f"{t.validation_target.trial_id}")
    if name == "full_fit":
        return f"spin test {t.calibration.trial_id} and out-and-back {t.out_and_back.trial_id}"
    return ""


def _no_log(log, state: MethodState) -> None:
    pass


def _log_backstep(log, state: MethodState) -> None:
    result = state.backstep.result
    for p in result.passes:  # one line per pass: the return-leg step it left [nT]
        log.info("backstep: pass %d: step %.1f nT%s", p.index, p.step_nT, " (starting coefficients)" if p.index == 0 else "")
    log.info("backstep: %d pass(es), final step %.1f nT, %s", len(result.passes) - 1, result.final_step_nT,
             "converged" if result.converged else "NOT converged")


def _log_gates(log, state: MethodState) -> None:
    failed = [g for g in state.gates if not g.passed]
    if failed:
        log.warning("gates: %d of %d failed: %s", len(failed), len(state.gates),
                    "; ".join(f"{g.name}: {g.message}" for g in failed))
    else:
        log.info("gates: all %d passed", len(state.gates))


def _log_full_fit(log, state: MethodState) -> None:
    step = state.full
    if step is None:
        log.warning("full_fit: refused: %s", state.full_error)
        return
    failed = [g.name for g in step.gates if not g.passed]
    log.info("full_fit: %s after %d evaluations, validation heading RMS %.2f deg, gates %s",
             "converged" if step.fit.converged else "NOT converged", step.fit.nfev, step.validation.heading_rms_deg,
             "all passed" if not failed else "failed: " + ", ".join(failed))


def _log_choice(log, state: MethodState) -> None:
    log.info("choose_model: %s — %s", state.choice.chosen, state.choice.reason)


_STEP_LOGS = {"backstep": _log_backstep, "gates": _log_gates, "full_fit": _log_full_fit, "choose_model": _log_choice}


__all__ = ["CalibrationRequest", "CalibrationOutcome", "CalibrationRun", "direct", "COEFFICIENTS_STEP",
           "compared_with", "run_metrics", "champion_challenger_reason"]
