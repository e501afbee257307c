"""Mutation testing of the code that decides what a vehicle steers by (issue 27): ``make mutation``.

Cosmic Ray (``cosmic-ray``, the project's test extra) changes one operator or constant at a time
in the scoped code and runs the tests that cover it; a mutant the tests do not fail *survives*.
The scope is the code whose silent bugs matter most, each with its covering tests (a full run
over calibration/, storage/ and vehicle/ takes hours on two cores):

- the quality gates (calibration/gates.py),
- the publication decision, champion against challenger (fleet/publication.py's ``decide``),
- the vehicle's signature and document verification (vehicle/client.py, ``canonical_bytes`` to
  ``verify_document``),
- the raw units (storage/units.py).

The run works on a copy of the tracked files in a temporary folder (Cosmic Ray edits the files
it mutates), one session per target, and prints per target the mutants tried, killed and
survived, the score (killed / (killed + survived)), and every survivor's place and change.
``python scripts/mutation.py [--target NAME ...] [--keep]``; exit 1 when a mutant survived.
Cosmic Ray runs the mutants in random order, so a run stopped early has scored a random sample.

``--recheck DIR`` takes a kept run (``--keep``; stopped early or not) and runs its survivors
again with the tests as they are now (after writing tests for them), the code restored; the
mutants the stopped run never reached are counted as not run.

May import: the standard library, cosmic_ray.
"""

from __future__ import annotations

import argparse
import ast
import os
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from cosmic_ray.work_db import WorkDB, use_db
from cosmic_ray.work_item import TestOutcome, WorkerOutcome, WorkResult

REPO = Path(__file__).resolve().parents[1]
#: Cosmic Ray's programs, beside this Python's.
BIN = Path(sys.executable).parent
#: Seconds a test run of one mutant may take before it counts as killed (a mutant that hangs).
TEST_TIMEOUT_S = 90
#: Cosmic Ray's operators left out: an arithmetic operator replaced by a shift or a bitwise one
#: (each arithmetic operator otherwise gives eleven mutants; its replacements by the other
#: arithmetic operators are kept, and are killed or not by the same tests).
EXCLUDED_OPERATORS = (r"core/ReplaceBinaryOperator_\w+_(LShift|RShift|BitAnd|BitOr|BitXor)$",)


@dataclass(frozen=True)
class Target:
    """One scoped piece of code: its file, the functions mutated (empty: the whole file) and its tests."""

    name: str
    module: str
    functions: tuple[str, ...]
    tests: tuple[str, ...]

    def line_spans(self, root: Path) -> tuple[str, ...]:
        """The functions' lines as Cosmic Ray's line filter takes them ("first-last")."""
        tree = ast.parse((root / self.module).read_text())
        found = {n.name: n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}
        missing = [f for f in self.functions if f not in found]
        if missing:
            raise SystemExit(f"mutation target {self.name}: {self.module} has no function {', '.join(missing)}")
        return tuple(f"{found[f].lineno}-{found[f].end_lineno}" for f in self.functions)


TARGETS = (
    Target("gates", "calibration/gates.py", (),
           ("tests/calibration/test_gates.py", "tests/calibration/test_reasons.py")),
    Target("publication", "fleet/publication.py", ("_finite", "decide"),
           ("tests/test_publication_decide.py",)),
    Target("signing", "vehicle/client.py",
           ("canonical_bytes", "key_id", "load_public_keys", "_no_constants", "_no_duplicates", "parse_document",
            "check_min_level", "verify_document"),
           ("tests/vehicle/test_verify_document.py", "tests/vehicle/test_client_stub.py",
            "tests/vehicle/test_document_validators_agree.py")),
    Target("units", "storage/units.py", (), ("tests/storage/test_units.py",)),
)


@dataclass(frozen=True)
class Score:
    """A target's outcome: mutants tried (not skipped), killed, survived, and the survivors' descriptions."""

    target: str
    tried: int
    killed: int
    survived: int
    incompetent: int
    survivors: tuple[str, ...]
    seconds: float
    skipped_in_annotations: int = 0
    not_run: int = 0

    @property
    def score(self) -> float:
        judged = self.killed + self.survived
        return self.killed / judged if judged else float("nan")


def _config(target: Target, python: str, root: Path) -> str:
    tests = " ".join(target.tests)
    lines = ""
    if target.functions:
        spans = ", ".join(f'"{span}"' for span in target.line_spans(root))
        lines = f'\n[cosmic-ray.filters.line-filter]\nlines = {{ "{target.module}" = [{spans}] }}\n'
    excluded = ", ".join(f"'{e}'" for e in EXCLUDED_OPERATORS)
    return (f'[cosmic-ray]\nmodule-path = "{target.module}"\ntimeout = {TEST_TIMEOUT_S}\nexcluded-modules = []\n'
            f'test-command = "{python} -m pytest -x -q -p no:cacheprovider {tests}"\n'
            f'\n[cosmic-ray.distributor]\nname = "local"\n'
            f'\n[cosmic-ray.filters.operators-filter]\nexclude-operators = [{excluded}]\n{lines}')


def annotation_spans(source: str) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """(start, end) (line, column) of every annotation: with ``from __future__ import
    annotations`` they are never evaluated, so a mutant there is equivalent (it cannot fail)."""
    spans = []
    for node in ast.walk(ast.parse(source)):
        found = []
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            a = node.args
            found = [x.annotation for x in (*a.posonlyargs, *a.args, *a.kwonlyargs, a.vararg, a.kwarg)
                     if x is not None and x.annotation is not None] + ([node.returns] if node.returns else [])
        elif isinstance(node, ast.AnnAssign):
            found = [node.annotation]
        spans += [((x.lineno, x.col_offset), (x.end_lineno, x.end_col_offset)) for x in found]
    return spans


def skip_annotation_mutants(session: Path, root: Path, module: str) -> int:
    """Mark the session's mutants inside annotations as skipped; returns how many."""
    spans = annotation_spans((root / module).read_text())
    skipped = []
    with use_db(str(session), WorkDB.Mode.open) as db:
        for item in db.pending_work_items:
            start = tuple(item.mutations[0].start_pos)
            if any(a <= start < b for a, b in spans):
                skipped.append(item.job_id)
        db.set_multiple_results(skipped, WorkResult(worker_outcome=WorkerOutcome.SKIPPED))
    return len(skipped)


def _copy_tree(dest: Path) -> None:
    files = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                           capture_output=True, check=True).stdout.decode().split("\0")
    for name in filter(None, files):
        source = REPO / name
        if source.is_file() and not source.is_symlink():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, dest / name)


def _describe(item, result) -> str:
    m = item.mutations[0]
    diff = " | ".join(line for line in (result.diff or "").splitlines()
                      if line.startswith(("+", "-")) and not line.startswith(("+++", "---")))
    return f"{m.module_path}:{m.start_pos[0]} {m.operator_name}: {diff}"


#: The output recorded for a mutant a stopped run never reached (``--recheck``).
NOT_RUN = "not run: the run was stopped before this mutant"


def _scores(target: Target, session: Path, started: float, equivalent: int) -> Score:
    killed = survived = incompetent = tried = not_run = 0
    survivors = []
    with use_db(str(session), WorkDB.Mode.open) as db:
        for item, result in db.completed_work_items:
            if result.worker_outcome == WorkerOutcome.SKIPPED:
                not_run += result.output == NOT_RUN
                continue
            tried += 1
            if result.test_outcome == TestOutcome.SURVIVED:
                survived += 1
                survivors.append(_describe(item, result))
            elif result.test_outcome == TestOutcome.INCOMPETENT:
                incompetent += 1
            else:
                killed += 1
    return Score(target.name, tried, killed, survived, incompetent, tuple(sorted(survivors)),
                 time.monotonic() - started, equivalent, not_run)


def recheck_target(target: Target, work: Path, env: dict) -> Score:
    """Run a kept session's survivors again against the current code and tests (see the module's notes)."""
    started = time.monotonic()
    config = work / f"mutation-{target.name}.toml"
    session = work / f"mutation-{target.name}.sqlite"
    _copy_tree(work)  # the current tests, and the module as it is (a stopped run may have left it mutated)
    with use_db(str(session), WorkDB.Mode.open) as db:
        never = [item.job_id for item in db.pending_work_items]
        db.set_multiple_results(never, WorkResult(worker_outcome=WorkerOutcome.SKIPPED, output=NOT_RUN))
        survived = [item.job_id for item, result in db.completed_work_items
                    if result.test_outcome == TestOutcome.SURVIVED]
    with sqlite3.connect(session) as con:  # Cosmic Ray's WorkDB cannot forget a result: its table can
        con.executemany("DELETE FROM work_results WHERE job_id = ?", [(j,) for j in survived])
    subprocess.run([str(BIN / "cosmic-ray"), "exec", str(config), str(session)], cwd=work, env=env, check=True)
    return _scores(target, session, started, 0)


def run_target(target: Target, work: Path, env: dict) -> Score:
    started = time.monotonic()
    config = work / f"mutation-{target.name}.toml"
    session = work / f"mutation-{target.name}.sqlite"
    config.write_text(_config(target, sys.executable, work))

    def cr(program: str, *args: str) -> None:
        subprocess.run([str(BIN / program), *args], cwd=work, env=env, check=True)

    cr("cosmic-ray", "init", str(config), str(session))
    if target.functions:
        cr("cr-filter-lines", "--config", str(config), str(session))
    cr("cr-filter-operators", str(session), str(config))
    equivalent = skip_annotation_mutants(session, work, target.module)
    cr("cosmic-ray", "exec", str(config), str(session))
    return _scores(target, session, started, equivalent)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python scripts/mutation.py", description=__doc__.splitlines()[0])
    p.add_argument("--target", action="append", choices=[t.name for t in TARGETS],
                   help="run only this target (repeatable); default every one")
    p.add_argument("--keep", action="store_true", help="keep the temporary copy and its session files")
    p.add_argument("--recheck", type=Path, metavar="DIR",
                   help="run the survivors of a kept run in DIR again with the current tests (implies --keep)")
    args = p.parse_args(argv)
    targets = [t for t in TARGETS if args.target is None or t.name in args.target]
    if args.recheck is not None:
        targets = [t for t in targets if (args.recheck / f"mutation-{t.name}.sqlite").exists()]
        args.keep = True
    work = args.recheck or Path(tempfile.mkdtemp(prefix="magcal-mutation-"))
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(PYTHONPATH=str(work), PYTHONDONTWRITEBYTECODE="1", OPENBLAS_NUM_THREADS="1")
    scores = []
    try:
        if args.recheck is None:
            _copy_tree(work)
        for target in targets:
            score = (recheck_target if args.recheck is not None else run_target)(target, work, env)
            scores.append(score)
            print(f"{score.target}: {score.tried} mutants, {score.killed} killed, {score.survived} survived, "
                  f"{score.incompetent} incompetent; score {score.score:.1%} ({score.seconds / 60:.1f} min; "
                  f"{score.skipped_in_annotations} mutants in annotations skipped as equivalent"
                  + (f"; {score.not_run} not run: the run was stopped" if score.not_run else "") + ")",
                  flush=True)
            for s in score.survivors:
                print(f"  survived {s}", flush=True)
    finally:
        if args.keep:
            print(f"sessions kept in {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)
    killed = sum(s.killed for s in scores)
    survived = sum(s.survived for s in scores)
    if killed + survived:
        print(f"total: {killed + survived} mutants judged, {killed} killed, {survived} survived; "
              f"score {killed / (killed + survived):.1%}")
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
