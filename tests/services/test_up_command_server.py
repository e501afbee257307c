"""The command server of ``magcal up`` (services/up_commands.py) as a real process: a command
handed to it prints, refuses and exits exactly as in its own process, in the caller's folder and
environment; Ctrl-C reaches it; a command already in the server never hands itself on; and a
caller with no server (or a dead socket) runs the command itself.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
MAGCAL = REPO / ".venv" / "bin" / "magcal"

#: A stand-in for `up`'s Prefect server (nothing listens): the commands run here never reach it.
SERVER_PREFECT_API_URL = "http://127.0.0.1:9/api"

#: Run in a caller process: hand argv to the server of home, exit with the command's code
#: (3 when there was no server to hand it to).
CALLER = ("import sys; from services.up_commands import run_in_up; code = run_in_up(sys.argv[1], sys.argv[2:]); "
          "raise SystemExit(3 if code is None else code)")


def _magcal() -> list[str]:
    return [str(MAGCAL)] if MAGCAL.exists() else [sys.executable, "-m", "services.cli"]


def _env(home: Path, **extra) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_API")}
    env.update(MAGCAL_HOME=str(home), **extra)
    return env


def _caller(home: Path, *argv: str, cwd: Path, env: dict | None = None, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", CALLER, str(home), *argv], cwd=cwd, env=env or _env(home),
                          capture_output=True, text=True, timeout=300, **kwargs)


@pytest.fixture(scope="module")
def served_store(tmp_path_factory, trial_files):
    """A store with AUV-01's trials and a running command server on it."""
    from services.up_commands import ping, socket_path
    from storage.store import Store

    home = tmp_path_factory.mktemp("served") / "home"
    store = Store.open(home)
    for kind in ("calibration", "out_and_back"):
        store.trials.ingest_file(trial_files["files"][kind], vehicle_id="AUV-01", kind=kind, source_name=f"{kind}.csv")
    log = open(home / "commands.log", "wb")
    server = subprocess.Popen([sys.executable, "-m", "services.up_commands", "--home", str(home)], cwd=REPO,
                              env=_env(home, PREFECT_API_URL=SERVER_PREFECT_API_URL), stdout=log,
                              stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        while not ping(home):
            assert server.poll() is None, (home / "commands.log").read_text()[-3000:]
            assert time.monotonic() < deadline, "the command server did not answer"
            time.sleep(0.3)
        assert oct(socket_path(home).stat().st_mode & 0o777) == "0o600"
        yield {"home": home, "server": server, "log": home / "commands.log"}
    finally:
        server.send_signal(signal.SIGTERM)
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(server.pid, signal.SIGKILL)
            server.wait()
        log.close()
    assert server.returncode == 0, (home / "commands.log").read_text()[-3000:]
    assert not socket_path(home).exists()


def test_a_handed_over_command_prints_and_exits_as_in_its_own_process(served_store, tmp_path):
    home = served_store["home"]
    direct = subprocess.run(_magcal() + ["trials", "--vehicle", "AUV-01", "--json"], cwd=tmp_path, env=_env(home),
                            capture_output=True, text=True, timeout=300)
    log_before = served_store["log"].read_text()
    handed = _caller(home, "trials", "--vehicle", "AUV-01", "--json", cwd=tmp_path)
    assert direct.returncode == handed.returncode == 0, handed.stderr
    assert json.loads(handed.stdout) == json.loads(direct.stdout) and handed.stderr == direct.stderr
    assert len(json.loads(handed.stdout)["data"]) == 2
    # The server ran it: its log names the child (the caller says so on a terminal only).
    [started] = [line for line in served_store["log"].read_text()[len(log_before):].splitlines()
                 if "runs magcal trials" in line]
    child_pid = int(started.split("pid ")[1].split()[0])
    assert child_pid != served_store["server"].pid
    deadline = time.monotonic() + 10  # reaped within a second of its end
    while f"pid {child_pid} ended: exit 0, " not in served_store["log"].read_text():
        assert time.monotonic() < deadline, served_store["log"].read_text()[-2000:]
        time.sleep(0.2)


def test_a_refusal_keeps_its_one_line_and_exit_code(served_store, tmp_path):
    home = served_store["home"]
    handed = _caller(home, "history", "--vehicle", "auv-01", cwd=tmp_path)
    assert handed.returncode == 2, handed.stderr
    lines = handed.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("magcal: error: ") and "did you mean AUV-01?" in lines[0]
    assert "Traceback" not in handed.stderr


def test_the_command_runs_in_the_callers_folder_and_environment(served_store, tmp_path, trial_files):
    """A relative path is the caller's; MAGCAL_* settings are the caller's (re-read in the
    child, not the server's cached ones)."""
    home = served_store["home"]
    folder = tmp_path / "here"
    folder.mkdir()
    handed = _caller(home, "config", "--json", cwd=folder, env=_env(home, MAGCAL_TOLERANCE_NT="37.5"))
    assert handed.returncode == 0, handed.stderr
    settings = {row["variable"]: row["value"] for row in json.loads(handed.stdout)["settings"]}
    assert float(settings["MAGCAL_TOLERANCE_NT"]) == 37.5
    (folder / "survey.csv").write_bytes(Path(trial_files["files"]["validation"]).read_bytes())
    handed = _caller(home, "ingest", "survey.csv", "--vehicle", "AUV-09", "--kind", "validation", "--json", cwd=folder)
    assert handed.returncode == 0, handed.stderr
    assert json.loads(handed.stdout)["trial"]["source_name"] == "survey.csv"
    handed = _caller(home, "ingest", "missing.csv", "--vehicle", "AUV-09", "--kind", "calibration", cwd=folder)
    assert handed.returncode == 2 and "no such file: missing.csv" in handed.stderr, handed.stderr


def test_the_server_gives_its_prefect_settings_and_marks_the_command():
    from services.up_commands import IN_SERVER_ENV, _child_environment

    saved = dict(os.environ)
    try:
        os.environ["PREFECT_API_URL"] = "http://up:1/api"
        env = _child_environment({"MAGCAL_HOME": "/h", "PREFECT_API_URL": "http://other:2/api", "PREFECT_X": "1"})
    finally:
        os.environ.clear()
        os.environ.update(saved)
    assert env["MAGCAL_HOME"] == "/h" and env["PREFECT_API_URL"] == "http://up:1/api" and "PREFECT_X" not in env
    assert env[IN_SERVER_ENV] == str(os.getpid())


def test_a_command_in_the_server_never_hands_itself_on(served_store, tmp_path):
    from services.up_commands import IN_SERVER_ENV

    home = served_store["home"]
    handed = _caller(home, "trials", cwd=tmp_path, env=_env(home, **{IN_SERVER_ENV: "1"}))
    assert handed.returncode == 3 and handed.stdout == ""  # nothing handed over: the caller would run it


def test_ctrl_c_reaches_the_command(served_store, tmp_path):
    home = served_store["home"]
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    # A file at the inbox's top is refused on sight (no ingest, no Prefect): its "failed" line
    # on the caller's stderr says the watcher has made its first poll and waits in its loop.
    (inbox / "stray.csv").write_text("time,mag_x\n")
    err_path = tmp_path / "caller.stderr"
    with open(err_path, "w") as err:
        caller = subprocess.Popen([sys.executable, "-c", CALLER, str(home), "watch", str(inbox), "--interval", "1"],
                                  cwd=tmp_path, env=_env(home), stdout=subprocess.PIPE, stderr=err, text=True)
    try:
        deadline = time.monotonic() + 120
        while "failed     stray.csv:" not in err_path.read_text():
            assert caller.poll() is None, err_path.read_text()
            assert time.monotonic() < deadline, f"the watcher never polled: {err_path.read_text()}"
            time.sleep(0.2)
        caller.send_signal(signal.SIGINT)
        caller.communicate(timeout=60)
    finally:
        if caller.poll() is None:
            caller.kill()
    stderr = err_path.read_text()
    # What `magcal watch` does on Ctrl-C in its own process: stop after the file in hand, exit 0.
    assert caller.returncode == 0, stderr
    assert stderr.rstrip().endswith("magcal: stopped") and "Traceback" not in stderr


def test_without_a_server_the_caller_runs_the_command_itself(tmp_path):
    home = tmp_path / "home"
    (home / "up").mkdir(parents=True)
    (home / "up" / "commands.sock").write_text("")  # a stale file, nothing listens
    handed = _caller(home, "trials", cwd=tmp_path)
    assert handed.returncode == 3 and handed.stdout == ""


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to become another user (CI runs as root)")
def test_another_user_cannot_use_the_server(served_store):
    """The socket is 0600: a process of another user cannot connect, and runs its command itself."""
    from services.up_commands import run_in_up, socket_path

    # Let the other user reach the socket file (x on every folder above it), so that only the
    # socket's own mode stands in the way.
    folders = [p for p in socket_path(served_store["home"]).parents if p != Path("/")]
    modes = {p: p.stat().st_mode & 0o7777 for p in folders}
    for p in folders:
        os.chmod(p, modes[p] | 0o001)
    try:
        code = _run_as_nobody(lambda: run_in_up(served_store["home"], ["trials"]))
    finally:
        for p, mode in modes.items():
            os.chmod(p, mode)
    assert code == 3


def _run_as_nobody(call) -> int:
    pid = os.fork()
    if pid == 0:  # become nobody, then try the server
        code = 4
        try:
            os.chdir("/")
            os.setgid(65534)
            os.setuid(65534)
            code = call()
            code = 3 if code is None else code
        except BaseException as e:
            os.write(2, f"child: {e!r}\n".encode())
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status)


def test_a_caller_that_gives_up_before_go_runs_nothing_twice(served_store, tmp_path, trial_files):
    """A caller that stops waiting (no ``go``) runs the command itself: the child must then not
    run it too. Here the caller hangs up after the pid: the ingest never happens."""
    import socket

    from services.up_commands import _send_request, socket_path
    from storage.store import Store

    home = served_store["home"]
    (tmp_path / "late.csv").write_bytes(Path(trial_files["files"]["validation"]).read_bytes())
    null = [os.open(os.devnull, os.O_RDWR) for _ in range(3)]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
            sock.connect(str(socket_path(home)))
            _send_request(sock, {"argv": ["ingest", "late.csv", "--vehicle", "AUV-07", "--kind", "validation"],
                                 "cwd": str(tmp_path), "env": _env(home)}, null)
            pid = int(sock.makefile("rb").readline().split()[1])
    finally:
        for fd in null:
            os.close(fd)
    deadline = time.monotonic() + 10
    while f"pid {pid} ended: exit 0, " not in served_store["log"].read_text():
        assert time.monotonic() < deadline, served_store["log"].read_text()[-2000:]
        time.sleep(0.2)
    assert Store.open(home).trials.list("AUV-07") == ([], 0)
