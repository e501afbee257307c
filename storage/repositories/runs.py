"""Calibration runs: their rows, steps, back-stepping passes, gate results and leases.

Owns the tables ``calibration_runs``, ``run_steps``, ``backstep_passes`` and ``gate_results``. A
run is recorded in the shape of :class:`calibration.record.RunRecord` (its schema version kept
with the inputs) and carries the lease its owning process renews (:mod:`storage.leases`; see
storage/README.md, "Calibration runs").

May import: calibration (the run record, reasons), storage's helper modules, the standard library.
"""

from __future__ import annotations

import datetime as _dt
import os
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from calibration.reasons import upgrade_gates
from calibration.record import (SCHEMA_VERSION as RECORD_SCHEMA_VERSION, RunRecord, StepRecord,
                                read_run_record, record_json)
from storage import _faults, leases
from storage.atomic import HOST, pid_alive
from storage.catalog import transaction
from storage.errors import ConflictError, NotFoundError, StoreError
from storage.names import FINAL_RUN_STATUSES, RUN_STATUSES
from storage.paths import check_run_id, check_vehicle_id
from storage.redact import home_relative
from storage.rows import (fetch_dicts, fetch_page, gate_records, has_failed_gate, iso_utc, json_text, json_value,
                          utc_now)
from storage.vehicles import ensure_vehicle


def lease_expiry(now: _dt.datetime) -> _dt.datetime:
    """When a lease renewed at ``now`` runs out (:func:`storage.leases.run_lease_s` later)."""
    return now + _dt.timedelta(seconds=leases.run_lease_s())


def abandoned_runs(con) -> list[dict]:
    """Running runs whose process is gone, each ``{"run_id", "error"}`` with the reason in words."""
    rows = con.execute("SELECT run_id, owner_host, owner_pid, lease_expires_at, created_at FROM calibration_runs "
                       "WHERE status = 'running'").fetchall()
    now = utc_now()
    found = []
    for run_id, host, pid, expires, created in rows:
        if host == HOST and pid is not None and pid != os.getpid() and not pid_alive(pid):
            why = f"its process {pid} on {host} is gone"
        elif expires is not None and expires < now:
            why = f"its lease ran out at {iso_utc(expires)} (process {pid} on {host} stopped renewing it)"
        elif expires is None and (now - created).total_seconds() > leases.LEGACY_RUN_STALE_S:
            why = f"it has no lease (started by an older magcal) and was still running after " \
                  f"{leases.LEGACY_RUN_STALE_S / 3600:g} h"
        else:
            continue
        found.append({"run_id": run_id, "error": f"abandoned: {why}; start the calibration again"})
    return found


def mark_abandoned_in(con) -> list[dict]:
    """End the abandoned runs (:func:`abandoned_runs`) on ``con``, inside the caller's
    transaction under the exclusive lock; return them.

    A run whose version the catalog holds (issue 25 item 5: its process died after storing it,
    before the run's row said so — a catalog written by a magcal before the two were one
    transaction) is completed from the catalog: 'succeeded' (or 'rejected' when the version
    was), its version linked, its gates the version's — never 'failed', which would tell the
    engineer to calibrate again what is already published. Any other is marked 'failed'."""
    found = abandoned_runs(con)
    now = utc_now()
    for run in found:
        stored = con.execute("SELECT version, status, document FROM coefficient_versions WHERE run_id = ? "
                             "ORDER BY version DESC LIMIT 1", [run["run_id"]]).fetchone()
        if stored is None:
            con.execute("UPDATE calibration_runs SET status = 'failed', error = ?, finished_at = ?, "
                        "metrics = coalesce(metrics, '{}') WHERE run_id = ? AND status = 'running'",
                        [run["error"], now, run["run_id"]])
            continue
        version, version_status, document = stored
        quality = (json_value(document) or {}).get("quality") or {}
        outcome = RunOutcome(run["run_id"], "rejected" if version_status == "rejected" else "succeeded",
                             metrics={"completed_from_catalog": True}, gates=_gate_list(quality.get("gates")))
        finish_in(con, outcome, version=int(version), home=None, at=now)
        run.update(error=None, completed=outcome.status, version=int(version))
    return found


def _gate_list(gates) -> list[dict]:
    """The gate records of a stored document that :func:`storage.rows.gate_records` takes."""
    wanted = {"name", "passed", "code", "message"}
    return [g for g in (gates if isinstance(gates, list) else []) if isinstance(g, dict) and wanted <= set(g)]


@dataclass(frozen=True)
class RunOutcome:
    """How a calibration run ends: what :meth:`RunRepository.finish` records, or what
    :meth:`storage.repositories.versions.VersionRepository.add` records in the version's own
    transaction (``finishes=``), so a run and its version never contradict each other."""

    run_id: str
    status: str
    metrics: dict = field(default_factory=dict)
    gates: list = field(default_factory=list)
    error: str | None = None

    def __post_init__(self) -> None:
        check_run_id(self.run_id)
        if self.status not in FINAL_RUN_STATUSES:
            raise StoreError(f"run status must be one of {', '.join(FINAL_RUN_STATUSES)}, got {self.status!r}")


def finish_in(con, outcome: RunOutcome, *, version: int | None, home: Path | None, at=None) -> None:
    """Close the running run of ``outcome`` on ``con``, inside the caller's transaction (see
    :meth:`RunRepository.finish`). ConflictError if it is no longer running."""
    current = _run_status(con, outcome.run_id)
    if current != "running":
        raise ConflictError(f"run {outcome.run_id} is already finished ({current})")
    error = home_relative(outcome.error, home)  # never the server's absolute paths (issue 13 item 8)
    con.execute("UPDATE calibration_runs SET status = ?, metrics = ?, error = ?, version = ?, finished_at = ? "
                "WHERE run_id = ?",
                [outcome.status, json_text(outcome.metrics or {}), error, version, at or utc_now(), outcome.run_id])
    con.execute("DELETE FROM gate_results WHERE run_id = ?", [outcome.run_id])
    for i, gate in enumerate(gate_records(outcome.gates), start=1):
        con.execute("INSERT INTO gate_results VALUES (?, ?, ?, ?, ?)",
                    [outcome.run_id, i, str(gate.get("name", f"gate {i}")), gate.get("passed"), json_text(gate)])


def backstep_passes(step: str, outputs) -> list | None:
    """The passes a ``backstep`` step's outputs (as JSON) hold, which the run keeps beside its
    steps (``backstep_passes``); None for any other step or a refusal."""
    result = outputs.get("result") if step == "backstep" and isinstance(outputs, dict) else None
    passes = result.get("passes") if isinstance(result, dict) else None
    return passes if isinstance(passes, list) else None


def _replace_passes(con, run_id: str, passes: list[dict]) -> None:
    """Every back-stepping pass of a run (replacing any recorded before), in order."""
    con.execute("DELETE FROM backstep_passes WHERE run_id = ?", [run_id])
    for i, p in enumerate(passes, start=1):
        con.execute("INSERT INTO backstep_passes VALUES (?, ?, ?)", [run_id, i, json_text(p)])


def run_dict(row: dict) -> dict:
    """A ``calibration_runs`` row as the run's dict (the record's schema version lifted to the top)."""
    inputs = json_value(row["inputs"])
    # The record's schema version is kept with the run's inputs; runs written before it have none (version 1).
    version = inputs.pop("schema_version", None) if isinstance(inputs, dict) else None
    return {"run_id": row["run_id"], "vehicle_id": row["vehicle_id"], "status": row["status"],
            **({} if version is None else {"schema_version": version}),
            "inputs": inputs, "parameters": json_value(row["parameters"]),
            "metrics": json_value(row["metrics"]), "error": row["error"], "version": row["version"],
            "created_at": iso_utc(row["created_at"]), "finished_at": iso_utc(row["finished_at"])}


def _own_run(con, run_id: str) -> bool:
    """Make this process the owner of a running run and renew its lease; False if not running."""
    return con.execute("UPDATE calibration_runs SET owner_host = ?, owner_pid = ?, lease_expires_at = ? "
                       "WHERE run_id = ? AND status = 'running' RETURNING run_id",
                       [HOST, os.getpid(), lease_expiry(utc_now()), run_id]).fetchone() is not None


def _run_status(con, run_id: str) -> str:
    row = con.execute("SELECT status FROM calibration_runs WHERE run_id = ?", [run_id]).fetchone()
    if row is None:
        raise NotFoundError(f"no calibration run {run_id}")
    return row[0]


class RunRepository:
    """The calibration runs of the store at ``home`` (built by :class:`storage.store.Store` as ``store.runs``).

    Runs this process owns are renewed by :data:`storage.leases.HEARTBEAT` through :meth:`renew_leases`.
    """

    def __init__(self, home: Path, catalog):
        self.home = home
        self._catalog = catalog

    def create(self, vehicle_id: str, inputs: dict, parameters: dict) -> str:
        """Record a calibration run as 'running', owned by this process (see :mod:`storage.leases`:
        its lease is renewed until the run finishes); return its id."""
        check_vehicle_id(vehicle_id)
        run_id = "run_" + uuid.uuid4().hex[:16]
        now = utc_now()
        with self._catalog.exclusive() as con, transaction(con):
            ensure_vehicle(con, vehicle_id)
            con.execute("INSERT INTO calibration_runs (run_id, vehicle_id, status, inputs, parameters, created_at, "
                        "owner_host, owner_pid, lease_expires_at) VALUES (?, ?, 'running', ?, ?, ?, ?, ?, ?)",
                        [run_id, vehicle_id, json_text(dict(inputs or {}, schema_version=RECORD_SCHEMA_VERSION)),
                         json_text(parameters or {}), now, HOST, os.getpid(), lease_expiry(now)])
        leases.HEARTBEAT.hold(self, run_id)
        return run_id

    def claim(self, run_id: str) -> None:
        """Take over a running run created by another process (the API hands runs to workers):
        this process now owns it and renews its lease. ConflictError if it is no longer running."""
        check_run_id(run_id)
        with self._catalog.exclusive() as con, transaction(con):
            status = _run_status(con, run_id)
            if status != "running":
                raise ConflictError(f"run {run_id} is {status}, not running: it cannot be taken over")
            _own_run(con, run_id)
        leases.HEARTBEAT.hold(self, run_id)

    def renew_leases(self, run_ids: list[str]) -> list[str]:
        """Renew the leases of those of ``run_ids`` this process still owns and that still run;
        return them (the heartbeat thread calls this)."""
        if not run_ids:
            return []
        with self._catalog.exclusive() as con, transaction(con, analytics=False):  # a lease is liveness, not history
            rows = con.execute("UPDATE calibration_runs SET lease_expires_at = ? WHERE status = 'running' "
                               "AND owner_host = ? AND owner_pid = ? AND list_contains(?, run_id) RETURNING run_id",
                               [lease_expiry(utc_now()), HOST, os.getpid(), list(run_ids)]).fetchall()
        return [r[0] for r in rows]

    def mark_abandoned(self) -> list[dict]:
        """End every running run whose process is gone (a dead process of this host, or a lease
        that ran out): 'failed', or completed from its stored version (:func:`mark_abandoned_in`);
        return them as ``{"run_id", "error"}``. Cheap when there are none."""
        with self._catalog.shared() as con:
            if not abandoned_runs(con):
                return []
        with self._catalog.exclusive() as con, transaction(con):
            return mark_abandoned_in(con)

    def record_step(self, run_id: str, record: StepRecord) -> None:
        """Append one step — its typed inputs and outputs (a refusal: :class:`calibration.record.StepRefusal`) and
        duration [s] (:class:`calibration.record.StepRecord`; its ``seq`` is the store's) — to a
        run; a ``backstep`` step's passes are stored with it, in the same transaction. The process
        that records into a running run owns it (and renews its lease) from then on."""
        check_run_id(run_id)
        if not isinstance(record, StepRecord):
            raise StoreError(f"run {run_id}: a step is recorded as a calibration.record.StepRecord, "
                             f"not {type(record).__name__}")
        inputs, outputs = record_json(record.inputs), record_json(record.outputs)
        passes = backstep_passes(record.step, outputs)
        with self._catalog.exclusive() as con, transaction(con):
            _run_status(con, run_id)
            owned = _own_run(con, run_id)
            if passes is not None:
                _replace_passes(con, run_id, passes)
            con.execute("INSERT INTO run_steps SELECT ?, coalesce(max(seq), 0) + 1, ?, ?, ?, ?, ? "
                        "FROM run_steps WHERE run_id = ?",
                        [run_id, record.step, json_text(inputs or {}), json_text(outputs or {}),
                         float(record.duration_s or 0.0), utc_now(), run_id])
        _faults.hook("run_step_after_commit", self.home)
        if owned:
            leases.HEARTBEAT.hold(self, run_id)

    def finish(self, run_id: str, status: str, metrics: dict, gates: list[dict], error: str | None = None,
               version: int | None = None) -> None:
        """Close a running run with its outcome, metrics and gate results (see
        :func:`storage.rows.gate_records`: each with its ``code`` and ``message``)."""
        outcome = RunOutcome(run_id, status, metrics=metrics or {}, gates=list(gates or []), error=error)
        with self._catalog.exclusive() as con, transaction(con):
            finish_in(con, outcome, version=version, home=self.home)
        leases.HEARTBEAT.release(run_id)

    def get(self, run_id: str) -> dict:
        """A run with its steps, back-stepping passes and gate results."""
        check_run_id(run_id)
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute("SELECT * FROM calibration_runs WHERE run_id = ?", [run_id]))
            if not rows:
                raise NotFoundError(f"no calibration run {run_id}")
            steps = fetch_dicts(con.execute("SELECT seq, step, inputs, outputs, duration_s, recorded_at FROM run_steps "
                                      "WHERE run_id = ? ORDER BY seq", [run_id]))
            passes = con.execute("SELECT data FROM backstep_passes WHERE run_id = ? ORDER BY pass_index",
                                 [run_id]).fetchall()
            gates = con.execute("SELECT data FROM gate_results WHERE run_id = ? ORDER BY seq", [run_id]).fetchall()
        run = run_dict(rows[0])
        run["steps"] = [{"seq": s["seq"], "step": s["step"], "inputs": json_value(s["inputs"]),
                         "outputs": json_value(s["outputs"]), "duration_s": s["duration_s"],
                         "recorded_at": iso_utc(s["recorded_at"])} for s in steps]
        run["passes"] = [json_value(p[0]) for p in passes]
        run["gates"] = upgrade_gates([json_value(g[0]) for g in gates])
        return run

    def get_record(self, run_id: str) -> RunRecord:
        """A run as the typed :class:`calibration.record.RunRecord`, a record written by an earlier
        schema version brought forward by its numbered upgrades (RecordError when it cannot be read)."""
        return read_run_record(self.get(run_id))

    def list(self, vehicle_id: str | None = None, since=None, until=None, status: str | None = None,
             limit: int = 50, offset: int = 0, reason: str | None = None) -> tuple[list[dict], int]:
        """Runs, newest first; returns (page, total). Runs whose process is gone are marked
        failed first (:meth:`mark_abandoned`), so 'running' means running. ``reason``: only
        runs with a failed gate of that code or caused by it (``backstep_implausible_sz``…)."""
        if status is not None and status not in RUN_STATUSES:
            raise StoreError(f"run status must be one of {', '.join(RUN_STATUSES)}, got {status!r}")
        self.mark_abandoned()
        equal = {"vehicle_id": None if vehicle_id is None else check_vehicle_id(vehicle_id), "status": status}
        among = None
        with self._catalog.shared() as con:
            if reason is not None:
                gates: dict[str, list] = {}
                for run_id, data in con.execute("SELECT run_id, data FROM gate_results WHERE NOT passed "
                                                "ORDER BY run_id, seq").fetchall():
                    gates.setdefault(run_id, []).append(json_value(data))
                among = ("run_id", [r for r, g in gates.items() if has_failed_gate(g, str(reason))])
            rows, total = fetch_page(con, "calibration_runs", "*", equal, "created_at", since, until,
                                     "created_at DESC, run_id", limit, offset, among)
        return [run_dict(r) for r in rows], int(total)


__all__ = ["RunRepository", "RunOutcome", "abandoned_runs", "finish_in", "mark_abandoned_in", "run_dict",
           "lease_expiry"]
