"""``magcal up``: the whole service on one machine, from one command (issue 15 item 12).

Starts, each in its own process group with its output in ``<home>/up/logs/<name>.log``:

1. ``prefect server start`` on 127.0.0.1 (``--prefect-port``, default a free port), with its own
   PREFECT_HOME under the store (``<home>/up/prefect``, SQLite);
2. ``magcal worker``: serves this store's deployments (process_trial on ``trial.ingested``,
   calibrate, drift_check) on that server;
3. ``magcal serve``: the HTTP API (``--host``/``--port``, default MAGCAL_API_HOST/PORT);
4. ``magcal watch``: the inbox watcher on ``--inbox`` (default ``<home>/inbox``).

When all four answer, it writes ``<home>/up/service.json`` (:mod:`services.cli.service_file`: its
pid, the Prefect API URL, the API URL, the inbox, the children's pids and logs) and prints where
each is. While it runs, ``magcal calibrate`` on this store is submitted to its worker
(:mod:`pipelines.submission`: the command follows the run in the store), and the other flow
commands (``ingest --process``, ``watch``, ``demo``) run in their own process on ``up``'s Prefect
server when PREFECT_API_URL is unset (:func:`services.cli.service_file.adopt_running_service`)
instead of a temporary one (10-16 s).

Ctrl-C or SIGTERM stops the children in reverse order (SIGINT to each process group, then
SIGTERM, then SIGKILL after a grace period), removes ``service.json`` and exits 0. If a child
dies on its own, the others are stopped and ``up`` exits 1 naming it and its log. On Linux each
child also gets PR_SET_PDEATHSIG (SIGINT; SIGKILL for the worker), so even a SIGKILL of ``up`` leaves
no orphan behind.

May import: storage, pipelines (automation names, Prefect's environment defaults), config.settings,
services.cli (exits, service_file), the standard library.
"""

from __future__ import annotations

import ctypes
import datetime as _dt
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

from config.settings import get_settings
from pipelines._env import DEFAULTS
from pipelines.names import SERVED_FLOWS, deployment_name
from services.cli.exits import EXIT_OK
from services.cli.service_file import STATE_DIR, http_ok, read_running_service, service_file, state_dir
from storage.store import Store

EXIT_CHILD_DIED = 1

#: How long each part may take to answer [s]: a new Prefect SQLite database needs ~8 s on
#: two cores, the worker's first registration a few more.
START_TIMEOUT_S = {"prefect": 180.0, "api": 90.0, "worker": 180.0, "watcher": 60.0}

#: Grace periods when stopping [s]: after SIGINT, then after SIGTERM (then SIGKILL).
STOP_GRACE_S = (20.0, 5.0)


class UpError(OSError):
    """``magcal up`` cannot start (a port in use, already running) or a part of it died
    (code ``up_failed``); an OSError, so the CLI reports it in one line."""

    code = "up_failed"


# --------------------------------------------------------------------------------------------
# Children


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _port_free(host: str, port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


_PR_SET_PDEATHSIG = 1


def _death_signal_setter(sig: int):
    """A preexec_fn: in the child before exec, receive ``sig`` when ``up`` dies (Linux), even
    when ``up`` is SIGKILLed and could stop nothing itself."""
    def setup():  # pragma: no cover - runs in the forked child
        if _LIBC is not None:
            _LIBC.prctl(_PR_SET_PDEATHSIG, int(sig))
    return setup


try:
    _LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None
except OSError:
    _LIBC = None


@dataclass
class Child:
    """One part of the service: its command, its log and, once started, its process."""

    name: str
    command: list[str]
    env: dict
    log: Path
    where: str = ""
    #: Sent by the kernel when ``up`` dies without stopping it. SIGINT stops every part
    #: cleanly (Ctrl-C) but the worker: with the Prefect server gone at the same instant, its
    #: graceful shutdown retries the dead server for minutes (seen), so it gets SIGKILL.
    death_signal: int = signal.SIGINT
    process: subprocess.Popen | None = field(default=None, repr=False)

    def start(self, cwd: Path) -> None:
        self.log.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log, "ab") as out:
            self.process = subprocess.Popen(self.command, stdin=subprocess.DEVNULL, stdout=out,
                                            stderr=subprocess.STDOUT, env=self.env, cwd=str(cwd),
                                            start_new_session=True,
                                            preexec_fn=_death_signal_setter(self.death_signal))

    @property
    def pid(self) -> int | None:
        return None if self.process is None else self.process.pid

    def exited(self) -> int | None:
        return None if self.process is None else self.process.poll()

    def tail(self, n_chars: int = 1500) -> str:
        try:
            return self.log.read_text(errors="replace")[-n_chars:]
        except OSError:
            return ""

    def signal_group(self, sig) -> None:
        if self.process is None or self.process.poll() is not None:
            return
        try:
            os.killpg(self.process.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def wait(self, timeout_s: float) -> bool:
        if self.process is None:
            return True
        try:
            self.process.wait(timeout=timeout_s)
            return True
        except subprocess.TimeoutExpired:
            return False


def stop_children(children: list[Child]) -> None:
    """Stop in reverse start order: SIGINT to each group, then SIGTERM, then SIGKILL."""
    for child in reversed(children):
        if child.process is None or child.process.poll() is not None:
            continue
        child.signal_group(signal.SIGINT)
        if not child.wait(STOP_GRACE_S[0]):
            child.signal_group(signal.SIGTERM)
            if not child.wait(STOP_GRACE_S[1]):
                child.signal_group(signal.SIGKILL)
                child.wait(10.0)
    for child in children:
        _kill_group_leftovers(child)


def _kill_group_leftovers(child: Child) -> None:
    """Whatever a stopped child left in its process group (a flow-run subprocess, a server's
    own subprocess): SIGTERM, then SIGKILL."""
    if child.process is None:
        return
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(child.process.pid, 0)
        except (ProcessLookupError, PermissionError):
            return
        try:
            os.killpg(child.process.pid, sig)
        except (ProcessLookupError, PermissionError):
            return
        time.sleep(0.5)


def _wait_until(what: str, ready, child: Child, others: list[Child], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for c in others:
            code = c.exited()
            if code is not None:
                raise UpError(f"{c.name} exited with code {code} while starting; its log {c.log} ends:\n{c.tail()}")
        if ready():
            return
        time.sleep(0.5)
    raise UpError(f"{what} did not answer within {timeout_s:.0f} s; its log {child.log} ends:\n{child.tail()}")


def _post_json(prefect_api_url: str, path: str, body: dict):
    request = urllib.request.Request(prefect_api_url.rstrip("/") + path, data=json.dumps(body).encode(),
                                     headers={"Content-Type": "application/json"}, method="POST")
    with urllib.request.urlopen(request, timeout=3) as r:
        return json.loads(r.read())


def _worker_serves(prefect_api_url: str, name: str, expected: int) -> bool:
    """True when the worker serves: ``expected`` deployments of this name READY (registered and
    polled for runs: what an event needs) and its task worker subscribed (what a submitted flow
    needs: pipelines.submission; up's Prefect server is this store's alone, so any task worker
    there is this store's)."""
    try:
        deployments = _post_json(prefect_api_url, "/deployments/filter", {"deployments": {"name": {"any_": [name]}}})
        task_workers = _post_json(prefect_api_url, "/task_workers/filter", {})
        return sum(d.get("status") == "READY" for d in deployments) >= expected and len(task_workers) >= 1
    except (OSError, urllib.error.URLError, ValueError, AttributeError):
        return False


# --------------------------------------------------------------------------------------------
# The command


class _Stop(Exception):
    pass


def _on_signal(signum, frame):
    raise _Stop(signal.Signals(signum).name)


def _ignore_signals() -> None:
    """While stopping: a second Ctrl-C must not leave children behind."""
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, signal.SIG_IGN)


def plan_children(home: Path, *, prefect_port: int, host: str, port: int, inbox: Path, prefect_ui: bool,
                  interval_s: float) -> list[Child]:
    """The four children's commands and environments (nothing is started)."""
    logs = state_dir(home) / "logs"
    prefect_api_url = f"http://127.0.0.1:{prefect_port}/api"
    base = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    for k, v in DEFAULTS.items():
        base.setdefault(k, v)
    base.update(MAGCAL_HOME=str(home), PREFECT_HOME=str(state_dir(home) / "prefect"),
                PYTHONUNBUFFERED="1")
    server_env = dict(base, PREFECT_SERVER_ANALYTICS_ENABLED="false",
                      PREFECT_SERVER_UI_ENABLED="true" if prefect_ui else "false")
    client_env = dict(base, PREFECT_API_URL=prefect_api_url)
    py = sys.executable
    magcal = [py, "-m", "services.cli"]
    ui = f" (UI http://127.0.0.1:{prefect_port})" if prefect_ui else ""
    return [
        Child("prefect", [py, "-m", "prefect", "server", "start", "--host", "127.0.0.1", "--port", str(prefect_port),
                          "--no-background", "--analytics-off"] + ([] if prefect_ui else ["--no-ui"]),
              server_env, logs / "prefect.log", where=prefect_api_url + ui),
        Child("worker", magcal + ["worker", "--home", str(home)], client_env, logs / "worker.log",
              where="serves process_trial (on trial.ingested), the calibration of each level, drift_check, and "
                    "the flows submitted to it",
              death_signal=signal.SIGKILL),
        Child("api", magcal + ["serve", "--home", str(home), "--host", host, "--port", str(port)], client_env,
              logs / "api.log", where=f"http://{host}:{port} (OpenAPI at /docs)"),
        Child("watcher", magcal + ["watch", str(inbox), "--home", str(home), "--interval", f"{interval_s:g}"],
              client_env, logs / "watcher.log", where=f"{inbox}/<vehicle_id>/<kind>/<name>"),
    ]


def _write_service_file(home: Path, info: dict) -> None:
    path = service_file(home)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(info, indent=1) + "\n")
    os.replace(tmp, path)


def _remove_service_file(home: Path) -> None:
    path = service_file(home)
    try:
        if json.loads(path.read_text()).get("pid") == os.getpid():
            path.unlink()
    except (OSError, ValueError):
        pass


def cmd_up(args, out) -> int:
    home = Path(args.home_path)
    Store.open(home)  # `up` is a writing command: it creates the store
    running = read_running_service(home)
    if running is not None:
        raise UpError(f"magcal up is already running for {home} (pid {running['pid']}, Prefect at "
                      f"{running['prefect_api_url']}); stop it first")
    settings = get_settings()
    host = args.host or settings.api_host
    port = args.port or settings.api_port
    if not _port_free(host, port):
        raise UpError(f"port {port} on {host} is in use; choose another with --port")
    prefect_port = args.prefect_port or free_port()
    if not _port_free("127.0.0.1", prefect_port):
        raise UpError(f"port {prefect_port} on 127.0.0.1 is in use; choose another with --prefect-port")
    inbox = Path(args.inbox).expanduser().absolute() if args.inbox else home / "inbox"
    inbox.mkdir(parents=True, exist_ok=True)
    if os.environ.get("PREFECT_API_URL"):
        out.note(f"PREFECT_API_URL={os.environ['PREFECT_API_URL']} is ignored: `up` runs its own Prefect server")
    children = plan_children(home, prefect_port=prefect_port, host=host, port=port, inbox=inbox,
                             prefect_ui=args.prefect_ui, interval_s=args.interval)
    prefect, worker, api, watcher = children
    prefect_api_url = f"http://127.0.0.1:{prefect_port}/api"
    health_host = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
    previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    started = time.monotonic()
    try:
        out.note(f"starting the Prefect server on 127.0.0.1:{prefect_port} (PREFECT_HOME {home / STATE_DIR / 'prefect'})")
        prefect.start(home)
        _wait_until("the Prefect server", lambda: http_ok(prefect_api_url + "/health"), prefect, [prefect],
                    START_TIMEOUT_S["prefect"])
        out.note("starting the worker, the API and the inbox watcher")
        for child in (worker, api, watcher):
            child.start(home)
        _wait_until("the API", lambda: http_ok(f"http://{health_host}:{port}/healthz"), api, children,
                    START_TIMEOUT_S["api"])
        name = deployment_name(home)
        _wait_until("the worker", lambda: _worker_serves(prefect_api_url, name, len(SERVED_FLOWS)), worker,
                    children, START_TIMEOUT_S["worker"])
        info = {"pid": os.getpid(), "home": str(home), "prefect_api_url": prefect_api_url,
                "prefect_ui_url": f"http://127.0.0.1:{prefect_port}" if args.prefect_ui else None,
                "api_url": f"http://{health_host}:{port}", "inbox": str(inbox), "deployment": name,
                "started_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                "children": {c.name: {"pid": c.pid, "log": str(c.log), "where": c.where} for c in children}}
        _write_service_file(home, info)
        lines = [f"magcal up: the service of {home} is running ({time.monotonic() - started:.0f} s to start); "
                 "Ctrl-C or SIGTERM stops it"]
        lines += [f"  {c.name:<8} pid {c.pid:<7} {c.where}\n  {'':<8} log {c.log}" for c in children]
        lines.append(f"  magcal calibrate on this store is submitted to the worker while it runs (followed in the "
                     f"store); the other flow commands run on {prefect_api_url}")
        out.result(info, "\n".join(lines))
        while True:
            for child in children:
                code = child.exited()
                if code is not None:
                    raise UpError(f"{child.name} exited with code {code}; stopping the others. Its log {child.log} "
                                  f"ends:\n{child.tail()}")
            time.sleep(0.5)
    except _Stop as stop:
        _ignore_signals()
        out.note(f"{stop}: stopping the watcher, the API, the worker and the Prefect server")
        _remove_service_file(home)
        stop_children(children)
        out.note("stopped")
        return EXIT_OK
    except UpError as e:
        _ignore_signals()
        _remove_service_file(home)
        stop_children(children)
        first, _, tail = str(e).partition("\n")
        out.note(f"error: {first}")
        if tail.strip():
            sys.stderr.write(tail.rstrip() + "\n")
        return EXIT_CHILD_DIED
    finally:
        _remove_service_file(home)
        for s, handler in previous.items():
            signal.signal(s, handler)


__all__ = ["cmd_up", "plan_children", "UpError"]
