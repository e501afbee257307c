"""Start real servers on loopback for the deployment tests: PostgreSQL, Prefect, magcal.

Each helper starts a real process, waits until it answers, and stops it on exit. Nothing here
is mocked. PostgreSQL refuses to run as root, so as root it runs as the ``postgres`` user.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_http(url: str, timeout_s: float, proc: subprocess.Popen | None = None, log: pathlib.Path | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            tail = log.read_text()[-2000:] if log and log.exists() else ""
            raise RuntimeError(f"{url}: the process exited with {proc.returncode} before answering\n{tail}")
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status < 500:
                    return
        except Exception as e:  # not up yet
            last = e
        time.sleep(0.3)
    tail = log.read_text()[-2000:] if log and log.exists() else ""
    raise TimeoutError(f"{url} did not answer within {timeout_s:.0f} s ({last})\n{tail}")


def pg_bin(name: str) -> str | None:
    found = shutil.which(name)
    if found:
        return found
    for candidate in sorted(pathlib.Path("/usr/lib/postgresql").glob(f"*/bin/{name}"), reverse=True):
        return str(candidate)
    return None


def _as_postgres_user(cmd: list[str]) -> list[str]:
    if os.geteuid() != 0:
        return cmd
    return ["runuser", "-u", "postgres", "--", *cmd]


@contextlib.contextmanager
def postgres_server(base: pathlib.Path):
    """A throw-away PostgreSQL cluster on a free loopback port; yields its asyncpg URL."""
    initdb, postgres = pg_bin("initdb"), pg_bin("postgres")
    if not initdb or not postgres:
        raise FileNotFoundError("PostgreSQL is not installed (initdb/postgres not found)")
    if os.geteuid() == 0:
        # The postgres user cannot enter root's private temporary folders: give it its own.
        import tempfile

        base = pathlib.Path(tempfile.mkdtemp(prefix="magcal-pg-", dir="/tmp"))
        shutil.chown(base, "postgres")
    base.mkdir(parents=True, exist_ok=True)
    data = base / "pgdata"
    subprocess.run(_as_postgres_user([initdb, "-D", str(data), "-U", "prefect", "--auth=trust", "-E", "UTF8"]),
                   check=True, capture_output=True, timeout=120)
    port = free_port()
    log = base / "postgres.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(_as_postgres_user([postgres, "-D", str(data), "-p", str(port), "-h", "127.0.0.1",
                                                   "-k", str(base)]), stdout=out, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=1):
                    break
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"PostgreSQL did not start:\n{log.read_text()[-2000:]}")
                time.sleep(0.2)
        createdb = pg_bin("createdb")
        for _ in range(50):
            done = subprocess.run(_as_postgres_user([createdb, "-h", "127.0.0.1", "-p", str(port), "-U", "prefect",
                                                     "prefect"]), capture_output=True, timeout=30)
            if done.returncode == 0:
                break
            time.sleep(0.2)
        else:
            raise RuntimeError(f"createdb failed: {done.stderr.decode()[-500:]}")
        yield f"postgresql+asyncpg://prefect@127.0.0.1:{port}/prefect"
    finally:
        stop(proc, signal.SIGINT)
        shutil.rmtree(base, ignore_errors=True)


def stop(proc: subprocess.Popen, sig=signal.SIGTERM, timeout_s: float = 20) -> None:
    if proc.poll() is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, sig) if _is_group_leader(proc) else proc.send_signal(sig)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL) if _is_group_leader(proc) else proc.kill()
        proc.wait(timeout=10)


def _is_group_leader(proc: subprocess.Popen) -> bool:
    try:
        return os.getpgid(proc.pid) == proc.pid
    except ProcessLookupError:
        return False


def start_logged(cmd: list[str], log: pathlib.Path, env: dict) -> subprocess.Popen:
    """Start a command in its own process group with its output in ``log``."""
    out = open(log, "wb")
    return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True)


def venv_script(name: str) -> str:
    return str(pathlib.Path(sys.executable).parent / name)
