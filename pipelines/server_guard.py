"""Prefect's temporary server ends with the command that started it, however that ends (issue 25 item 7).

Without ``PREFECT_API_URL`` a flow command starts Prefect's temporary server, a ``uvicorn``
child process (≈200 MB). Prefect stops it at exit (``atexit``), which a SIGKILL, an OOM kill or a
crash of the interpreter skips: the server then runs on with parent 1, for ever. The command
cannot keep it in a process group of its own (Prefect starts it; and moving the command out of
its terminal's group would lose Ctrl-C), nor make it die with its parent (``PR_SET_PDEATHSIG``
is Linux's alone). So, as a supervisor would, :func:`guard_temporary_server` starts a small
watchdog process (the standard library only, ~10 MB, its own session so that a Ctrl-C meant
for the command does not end it first) that holds the read end of a pipe whose write end only
the command holds. The command writes the server's pid into the pipe the moment Prefect has
started it; when the pipe reaches its end — the command exited, or was killed — the watchdog
stops that process (SIGTERM, SIGKILL after 10 s) unless it is gone already (Prefect's own
``atexit`` stopped it). Portable to every POSIX system; the pid is checked to be Prefect's
server where ``/proc`` tells.

May import: prefect, the standard library.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

from prefect.server.api.server import SubprocessASGIServer
from prefect.settings import PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS

#: How often the command looks whether Prefect has started its server [s].
WATCH_EVERY_S = 0.05

#: The watchdog: reads pids until the pipe ends, then stops those still running. stdlib only.
WATCHDOG = r"""
import os, signal, sys, time

signal.signal(signal.SIGINT, signal.SIG_IGN)


def is_the_server(pid):
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return b"prefect.server.api.server" in f.read()
    except FileNotFoundError:
        return not os.path.isdir("/proc") and alive(pid)
    except OSError:
        return False


def alive(pid):
    try:
        os.kill(pid, 0)
        return True
    except ProcessLookupError:
        return False
    except PermissionError:
        return True


pids = [int(line) for line in sys.stdin if line.strip().isdigit()]  # the pipe's end: the command is gone
pids = [pid for pid in pids if is_the_server(pid)]
for pid in pids:
    os.kill(pid, signal.SIGTERM)
deadline = time.monotonic() + 10
while pids and time.monotonic() < deadline:
    time.sleep(0.1)
    pids = [pid for pid in pids if alive(pid) and is_the_server(pid)]
for pid in pids:
    os.kill(pid, signal.SIGKILL)
"""

_GUARDED: list[subprocess.Popen] = []


def guard_temporary_server() -> None:
    """Make the temporary server Prefect is about to start in this process end with it.

    Call before the first flow runs (nothing when ``PREFECT_API_URL`` names a server, or when
    this process already guards one)."""
    if os.environ.get("PREFECT_API_URL") or _GUARDED:
        return
    watchdog = subprocess.Popen([sys.executable, "-I", "-S", "-c", WATCHDOG], stdin=subprocess.PIPE,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                                text=True)
    _GUARDED.append(watchdog)
    deadline = time.monotonic() + float(PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS.value()) + 30
    threading.Thread(target=_report_server_pids, args=(SubprocessASGIServer(), watchdog.stdin, deadline),
                     name="magcal-server-guard", daemon=True).start()


def _report_server_pids(server: SubprocessASGIServer, pipe, deadline: float) -> None:
    """Write each server process Prefect starts (it starts another when its port was taken) into
    the watchdog's pipe, until Prefect has a running server or the start-up time is over."""
    reported = None
    while time.monotonic() < deadline:
        process = server.server_process
        if process is not None and process.pid != reported:
            try:
                pipe.write(f"{process.pid}\n")
                pipe.flush()
            except (BrokenPipeError, ValueError):  # the watchdog is gone: nothing more to do
                return
            reported = process.pid
        time.sleep(WATCH_EVERY_S)


__all__ = ["guard_temporary_server", "WATCHDOG"]
