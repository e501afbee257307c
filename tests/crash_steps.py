"""Crash a file write between each of its steps, in a real process, and say what the file holds.

A write function (``storage.atomic.atomic_write_bytes``, ``vehicle.client.atomic_write``) is run
in a child process that counts the file-system steps it takes — every audited ``open``,
``os.rename`` (also raised by ``os.replace``), ``os.remove``, ``os.mkdir``…, every ``fsync``, and
every ``write`` of a file opened for writing, both before it and half-way through its bytes —
and ends itself with ``os._exit`` (no ``finally``, no clean-up: a crash) just before step *k*.
:func:`crash_at_every_step` does that for k = 0, 1, … until a run completes, and returns what
the target file held after each crash. The steps are observed, not assumed, so a plain
``open(path, "wb").write(data)`` is crashed with the file truncated and half written.

:func:`completed_steps` returns the steps of a complete run in order, with the paths they touch,
for checks of durability ordering (the new bytes fsynced before the rename that shows them, the
folder fsynced after it) that a crash of a live process cannot show.

Run as a program (``python -m tests.crash_steps MODULE FUNCTION TARGET DATA_FILE CRASH_AT``) it
is the child. May import: the standard library (the child imports the write function's module).
"""

from __future__ import annotations

import builtins
import importlib
import io
import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

#: The child's exit status when it crashed itself at the chosen step.
CRASHED = 86
#: Audit events that change or open files (sys.addaudithook; os.replace raises "os.rename").
FILE_EVENTS = frozenset({"open", "os.rename", "os.remove", "os.mkdir", "os.truncate", "os.link",
                         "os.symlink", "os.chmod", "os.utime", "shutil.move", "shutil.copyfile"})
TWO_PATH_EVENTS = frozenset({"os.rename", "os.link", "os.symlink", "shutil.move", "shutil.copyfile"})
ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class CrashOutcome:
    """What the target held after the child crashed just before step ``step`` (None: no file)."""

    step: int
    content: bytes | None


def _run_child(module: str, function: str, target: Path, data: bytes, crash_at: int) -> subprocess.CompletedProcess:
    data_file = target.with_name(f".{target.name}.new-bytes")  # the child reads the new bytes from it
    data_file.write_bytes(data)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    return subprocess.run([sys.executable, "-m", "tests.crash_steps", module, function, str(target), str(data_file),
                           str(crash_at)], env=env, capture_output=True, text=True, timeout=120, cwd=ROOT)


def crash_at_every_step(module: str, function: str, target: Path, old: bytes | None, new: bytes,
                        max_steps: int = 200) -> tuple[list[CrashOutcome], bytes | None]:
    """Crash ``module.function(target, new)`` before each of its steps, the target holding ``old``
    (None: absent) before each run. Returns the outcome of every crash and the content after the
    run that completed."""
    outcomes = []
    for k in range(max_steps):
        if old is None:
            target.unlink(missing_ok=True)
        else:
            target.write_bytes(old)
        proc = _run_child(module, function, target, new, k)
        content = target.read_bytes() if target.exists() else None
        if proc.returncode == 0:
            return outcomes, content
        assert proc.returncode == CRASHED, f"the child failed at step {k} ({proc.returncode}): {proc.stderr[-2000:]}"
        outcomes.append(CrashOutcome(k, content))
    raise AssertionError(f"{module}.{function} did not complete within {max_steps} steps")


def completed_steps(module: str, function: str, target: Path, new: bytes) -> list[dict]:
    """The steps of one complete run of ``module.function(target, new)``, in order: ``{"step",
    "paths"}`` with the paths each touches (an fsync's or a write's file resolved from its fd)."""
    proc = _run_child(module, function, target, new, -1)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def assert_old_or_new(outcomes: list[CrashOutcome], old: bytes | None, new: bytes) -> None:
    """Every crash left the old content (or no file, where there was none) or the new, whole."""
    for o in outcomes:
        assert o.content in (old, new), (
            f"a crash before step {o.step} left {len(o.content or b'')} bytes "
            f"({(o.content or b'')[:40]!r}...): neither the old content nor the new")


def assert_durable_order(steps: list[dict], target: Path) -> None:
    """The new bytes reach ``target`` by a rename of a file that was fsynced after its last write,
    and the folder is fsynced after the rename (else a power cut may show an empty or old file)."""
    real = os.path.realpath

    def touches(s, path):
        return any(real(p) == real(path) for p in s["paths"])

    renames = [i for i, s in enumerate(steps) if s["step"] == "os.rename" and len(s["paths"]) == 2
               and real(s["paths"][1]) == real(target)]
    assert renames, f"nothing was renamed onto {target}: the new bytes were written in place ({steps})"
    r = renames[-1]
    source = steps[r]["paths"][0]
    writes = [i for i, s in enumerate(steps[:r]) if s["step"].startswith("write") and touches(s, source)]
    assert writes, f"the renamed file {source} was never written ({steps})"
    assert any(s["step"] == "fsync" and touches(s, source) for s in steps[writes[-1] + 1:r]), (
        f"{source} was not fsynced between its last write and its rename onto {target} ({steps})")
    assert any(s["step"] == "fsync" and touches(s, target.parent) for s in steps[r + 1:]), (
        f"the folder {target.parent} was not fsynced after the rename ({steps})")


# ---- the child -----------------------------------------------------------------------------

class _Steps:
    """Counts the child's steps; ends the process just before step ``crash_at``."""

    def __init__(self, crash_at: int):
        self.crash_at = crash_at
        self.active = False
        self.log: list[dict] = []

    def step(self, name: str, *paths) -> None:
        if not self.active:
            return
        if len(self.log) == self.crash_at:
            os._exit(CRASHED)
        self.log.append({"step": name, "paths": [str(p) for p in paths]})


def _fd_path(fd: int) -> str:
    try:
        return os.readlink(f"/proc/self/fd/{fd}")
    except OSError:
        return f"fd {fd}"


class _CountedFile:
    """A file opened for writing whose ``write`` is two steps: before any byte, and after half."""

    def __init__(self, raw, steps: _Steps):
        self._raw = raw
        self._steps = steps

    def write(self, data):
        path = _fd_path(self._raw.fileno())
        self._steps.step("write", path)
        half = len(data) // 2
        written = self._raw.write(data[:half])
        self._raw.flush()  # the half is in the file when the next step crashes
        self._steps.step("write-half", path)
        return written + self._raw.write(data[half:])

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._raw.close()
        return False

    def __getattr__(self, name):
        return getattr(self._raw, name)


def _child(argv: list[str]) -> int:
    module, function, target, data_file, crash_at = argv
    write = getattr(importlib.import_module(module), function)
    data = Path(data_file).read_bytes()
    steps = _Steps(int(crash_at))
    real_open, real_fsync = io.open, os.fsync

    def audit(event, args):
        if event in FILE_EVENTS:
            named = args[:2] if event in TWO_PATH_EVENTS else args[:1]
            steps.step(event, *[a for a in named if isinstance(a, (str, bytes, os.PathLike))])

    def counted_open(file, mode="r", *args, **kwargs):
        f = real_open(file, mode, *args, **kwargs)
        return _CountedFile(f, steps) if steps.active and any(c in mode for c in "wax+") else f

    def counted_fsync(fd):
        steps.step("fsync", _fd_path(fd if isinstance(fd, int) else fd.fileno()))
        return real_fsync(fd)

    sys.addaudithook(audit)
    io.open = builtins.open = counted_open
    os.fsync = counted_fsync
    steps.active = True
    write(Path(target), data)
    steps.active = False
    print(json.dumps(steps.log))
    return 0


if __name__ == "__main__":
    sys.exit(_child(sys.argv[1:]))
