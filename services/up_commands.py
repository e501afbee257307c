"""The command server of ``magcal up``: flow commands start warm (issue 15 item 12).

A flow command (``calibrate``, ``ingest --process``, ``watch``) spends most of its fixed cost
importing: Prefect alone takes ~1.5 s here, the numerics and the store ~1 s more, against ~1 s
of numerics on a small trial set. While ``magcal up`` runs, one of its children
(:func:`serve_commands`, ``python -m services.up_commands --home H``) has imported all of that
once and waits on a Unix socket, ``<home>/up/commands.sock`` (mode 0600).

A flow command on that store (:func:`run_in_up`, called by ``services.cli.main`` before any heavy
import) connects, sends its arguments, working folder and environment, and hands over its own
stdin, stdout and stderr (SCM_RIGHTS). The server forks; the child takes those three files as its
own, the caller's folder and environment (Prefect's settings stay those of ``up``: its server),
and runs ``services.cli.main`` with the same arguments, so the command prints, refuses and
exits exactly as it would have in its own process. The caller relays Ctrl-C/SIGTERM/SIGHUP to
the child and exits with the child's exit code.

Nothing runs in the server itself: it imports, listens and forks (fork is safe because it has
one thread and no open catalog connection; it checks the thread count before it listens). The
caller runs the command itself, in its own process, when there is no socket, when the server
does not answer, with ``-v``/``MAGCAL_LOG_LEVEL=DEBUG`` (Prefect's logging is set up at import,
so verbose output needs a process of its own), or when PREFECT_API_URL is set (that server,
not ``up``'s, was asked for).

Protocol (one connection per command): the caller sends a 4-byte big-endian length and a JSON
object ``{"argv": [...], "cwd": "...", "env": {...}}`` with its fds 0, 1, 2 attached; the server
forks and the child answers ``pid N``; the caller, now relaying signals to N, answers ``go``
(until then the child has started nothing, so a caller that gives up waiting can run the
command itself without running it twice); at the end the child sends ``exit C``. ``{"ping": true}`` without
fds is answered ``ok`` (``magcal up`` waits for that before it says the service runs). A
connection from another user (SO_PEERCRED) is closed unanswered.

May import: services (the CLI), pipelines, storage (in the server only); the caller's side uses
the standard library alone.
"""

from __future__ import annotations

import gc
import json
import os
import select
import signal
import socket
import struct
import sys
import threading
from pathlib import Path

SOCKET_NAME = "commands.sock"

#: The caller's wait for the server's first answer [s]; a server that does not answer in
#: this time is treated as absent and the command runs in its own process.
CONNECT_TIMEOUT_S = 5.0

#: The child's wait for the caller's go after it said its pid [s] (the caller answers at once).
GO_TIMEOUT_S = 30.0

#: The largest request accepted (arguments and environment) [bytes].
MAX_REQUEST_BYTES = 1 << 20

#: Set in a command run by the server (its pid): such a command never hands itself on again.
IN_SERVER_ENV = "MAGCAL_COMMAND_SERVER_PID"

#: Signals the caller relays to the child running its command.
RELAYED_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

#: Commands run at once; beyond, a caller runs its command in its own process.
MAX_RUNNING = 8

_LENGTH = struct.Struct(">I")


def socket_path(home) -> Path:
    """``<home>/up/commands.sock``: where ``magcal up``'s command server listens."""
    return Path(home) / "up" / SOCKET_NAME


# --------------------------------------------------------------------------------------------
# The caller's side (standard library only: it runs before any heavy import)


def _std_fds_open() -> bool:
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError:
            return False
    return True


def _connect(path: Path) -> socket.socket | None:
    try:
        if not path.exists():
            return None
    except OSError:  # a home this user may not look into: the command itself will say so
        return None
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(CONNECT_TIMEOUT_S)
    try:
        sock.connect(str(path))
    except OSError:  # a stale socket of an `up` that died, or not ours to use
        sock.close()
        return None
    return sock


def _send_request(sock: socket.socket, request: dict, fds: list[int]) -> None:
    payload = json.dumps(request).encode()
    data = _LENGTH.pack(len(payload)) + payload
    if fds:
        sent = socket.send_fds(sock, [data], fds)
        data = data[sent:]
    if data:
        sock.sendall(data)


def _read_line(stream) -> str | None:
    line = stream.readline()
    return line.decode(errors="replace").strip() if line else None


def ping(home) -> bool:
    """True when the command server of ``home`` answers."""
    sock = _connect(socket_path(home))
    if sock is None:
        return False
    with sock:
        try:
            _send_request(sock, {"ping": True}, [])
            return _read_line(sock.makefile("rb")) == "ok"
        except OSError:
            return False


def run_in_up(home, argv: list[str]) -> int | None:
    """Run ``magcal <argv>`` in the command server of a running ``magcal up`` on ``home`` and
    return its exit code; None when there is none to run it (the caller runs it itself)."""
    if os.environ.get(IN_SERVER_ENV) or not _std_fds_open():
        return None  # already in the command server (never hand a command on twice)
    sock = _connect(socket_path(home))
    if sock is None:
        return None
    with sock:
        stream = sock.makefile("rb")
        try:
            _send_request(sock, {"argv": list(argv), "cwd": os.getcwd(), "env": dict(os.environ)}, [0, 1, 2])
            first = _read_line(stream)
        except OSError:  # the server went away, or this folder is gone: the caller runs it
            return None
        if first is None or not first.startswith("pid "):
            return None  # refused (another user?) or gone: nothing ran
        child_pid = int(first.split()[1])
        if sys.stderr.isatty():  # for a person watching; a script keeps its one line per refusal
            sys.stderr.write(f"magcal: running in the command server of `magcal up` (pid {child_pid}); "
                             "-v runs it in this process\n")
            sys.stderr.flush()
        sock.settimeout(None)  # the command takes as long as it takes
        previous = {s: signal.signal(s, lambda signum, frame: _relay(child_pid, signum)) for s in RELAYED_SIGNALS}
        try:
            try:
                sock.sendall(b"go\n")
            except OSError:  # the child is gone before it started: nothing ran
                return None
            last = None
            while True:
                line = _read_line(stream)
                if line is None:
                    break
                last = line
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
    if last is not None and last.startswith("exit "):
        return int(last.split()[1])
    sys.stderr.write(f"magcal: error: the command ended in `magcal up`'s command server (pid {child_pid}) "
                     "without an exit status (killed?); see its log under <home>/up/logs/\n")
    return 1


def _relay(pid: int, signum: int) -> None:
    try:
        os.kill(pid, signum)
    except ProcessLookupError:
        pass


# --------------------------------------------------------------------------------------------
# The server's side


class CommandServerError(RuntimeError):
    """The command server cannot start safely (code ``command_server_failed``)."""

    code = "command_server_failed"


def _preload() -> None:
    """Import everything a flow command imports, once, before the first fork."""
    from pipelines import _env  # Prefect's defaults, set before Prefect is imported
    _env.prefect_defaults()
    # Each of these is imported here, once, so that every forked command starts with it loaded:
    import ppigrf  # noqa: F401  (~0.8 s: reads its coefficient file at import)
    import pipelines.backstep_level  # noqa: F401
    import pipelines.flows  # noqa: F401  (Prefect, the numerics, the store)
    import pipelines.inbox  # noqa: F401
    import pipelines.processing  # noqa: F401
    import pipelines.spin_level  # noqa: F401
    import services.cli  # noqa: F401
    import services.cli.admin  # noqa: F401  (the parser's admin commands)
    import services.cli.text  # noqa: F401
    import storage.formats  # noqa: F401
    # What Prefect itself imports at a flow's first call (~0.8 s: its engines, FastAPI's encoder
    # for the parameters, graphviz, anyio's loop, the IDNA codec of httpx's first request):
    import anyio._backends._asyncio  # noqa: F401
    import encodings.idna  # noqa: F401
    import fastapi.encoders  # noqa: F401
    import prefect.concurrency.context  # noqa: F401
    import prefect.concurrency.v1.context  # noqa: F401
    import prefect.engine  # noqa: F401
    import prefect.flow_engine  # noqa: F401
    import prefect.task_engine  # noqa: F401
    import prefect.telemetry.run_telemetry  # noqa: F401
    import prefect.utilities.visualization  # noqa: F401


def _peer_uid(conn: socket.socket) -> int:
    creds = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    return struct.unpack("3i", creds)[1]


def _receive_request(conn: socket.socket) -> tuple[dict, list[int]]:
    data, fds, _flags, _addr = socket.recv_fds(conn, 65536, 3)
    while len(data) < _LENGTH.size:
        more = conn.recv(65536)
        if not more:
            raise ConnectionError("request cut short")
        data += more
    (length,) = _LENGTH.unpack(data[:_LENGTH.size])
    if length > MAX_REQUEST_BYTES:
        raise ConnectionError(f"request of {length} bytes refused")
    data = data[_LENGTH.size:]
    while len(data) < length:
        more = conn.recv(65536)
        if not more:
            raise ConnectionError("request cut short")
        data += more
    return json.loads(data[:length]), list(fds)


def _child_environment(caller_env: dict) -> dict:
    """The caller's environment, with Prefect's settings those of this server (``up``'s): they
    were read when Prefect was imported, and its server is the point of running here."""
    env = {k: v for k, v in caller_env.items() if not k.startswith("PREFECT_")}
    env.update({k: v for k, v in os.environ.items() if k.startswith("PREFECT_")})
    env[IN_SERVER_ENV] = str(os.getpid())
    return env


def _run_command(conn: socket.socket, request: dict, fds: list[int]) -> int | None:
    """In the forked child: become the caller's command and run it; None when it did not start
    (the caller's folder is gone, or the caller did not say go: it runs the command itself)."""
    for s in (signal.SIGTERM, signal.SIGHUP, signal.SIGCHLD):
        signal.signal(s, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        os.chdir(request["cwd"])
    except OSError:
        return None
    # The caller says go once it relays signals and has said where the command runs; a caller
    # that gave up waiting for the pid (and so runs the command itself) never does.
    conn.sendall(f"pid {os.getpid()}\n".encode())
    conn.settimeout(GO_TIMEOUT_S)
    try:
        if conn.recv(3) != b"go\n":
            return None
    except OSError:
        return None
    conn.settimeout(None)
    sys.stdout.flush()
    sys.stderr.flush()
    for target, fd in zip((0, 1, 2), fds):
        os.dup2(fd, target)
        os.close(fd)
    sys.stdout.reconfigure(line_buffering=sys.stdout.isatty())
    sys.stderr.reconfigure(line_buffering=True)
    env = _child_environment(request["env"])
    os.environ.clear()
    os.environ.update(env)
    from config.settings import get_settings  # loaded by _preload; re-read from the caller's environment
    get_settings(fresh=True)
    import services.cli  # loaded by _preload
    try:
        code = services.cli.main(request["argv"])
    except SystemExit as e:  # argparse's usage errors and --help
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    except KeyboardInterrupt:
        code = 130
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
    return code


def _serve_one(listener: socket.socket, conn: socket.socket, running: set[int]) -> None:
    try:
        if _peer_uid(conn) != os.getuid():
            return
        request, fds = _receive_request(conn)
    except (OSError, ValueError, ConnectionError) as e:
        print(f"magcal commands: refused a request: {e}", file=sys.stderr, flush=True)
        return
    if request.get("ping"):
        conn.sendall(b"ok\n")
        return
    if len(fds) != 3 or not isinstance(request.get("argv"), list) or len(running) >= MAX_RUNNING:
        for fd in fds:  # unanswered: the caller runs its command itself
            os.close(fd)
        if len(running) >= MAX_RUNNING:
            print(f"magcal commands: {len(running)} commands running; the next runs in its caller", file=sys.stderr,
                  flush=True)
        return
    pid = os.fork()
    if pid == 0:  # the child: never returns into the server's loop
        code = 1
        try:
            listener.close()
            code = _run_command(conn, request, fds)
            if code is None:  # not started: the caller runs it
                code = 0
            else:
                conn.sendall(f"exit {code}\n".encode())
        except BaseException as e:  # pragma: no cover - a bug in the hand-over itself
            try:
                os.write(2, f"magcal: error: the command server could not run the command: {e}\n".encode())
            except OSError:
                pass
        finally:
            os._exit(code if isinstance(code, int) and 0 <= code < 256 else 1)
    running.add(pid)
    for fd in fds:
        os.close(fd)
    print(f"magcal commands: pid {pid} runs magcal {' '.join(request['argv'][:1])}", file=sys.stderr, flush=True)


def _reap_children(running: set[int]) -> None:
    """Collect the commands that ended, logging each one's exit code and CPU time (``bench up``
    reads the CPU time: the caller's own is only its hand-over)."""
    while True:
        try:
            pid, status, usage = os.wait4(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        running.discard(pid)
        print(f"magcal commands: pid {pid} ended: exit {os.waitstatus_to_exitcode(status)}, "
              f"{usage.ru_utime + usage.ru_stime:.3f} s CPU", file=sys.stderr, flush=True)


class _Stop(Exception):
    pass


def _on_stop(signum, frame):
    raise _Stop(signal.Signals(signum).name)


def serve_commands(home) -> int:
    """Import once, then run each flow command that connects in a fork of this process, until
    SIGINT/SIGTERM."""
    path = socket_path(Path(home).expanduser().absolute())
    _preload()
    # What the imports built is kept out of the collector's scans (the prefork pattern of the
    # gc module's documentation): the forked commands neither rescan it nor copy its pages.
    gc.collect()
    gc.freeze()
    if threading.active_count() != 1:
        raise CommandServerError(f"{threading.active_count()} threads after the imports: forking is not safe")
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        path.unlink()  # a socket left by an `up` that was killed (`up` refuses to run twice)
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    old_umask = os.umask(0o077)
    try:
        listener.bind(str(path))  # created owner-only (umask), then exactly 0600
        os.chmod(path, 0o600)
    finally:
        os.umask(old_umask)
    listener.listen(16)
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, _on_stop)
    print(f"magcal commands: listening on {path} (pid {os.getpid()})", file=sys.stderr, flush=True)
    running: set[int] = set()
    try:
        while True:
            ready, _, _ = select.select([listener], [], [], 1.0)
            _reap_children(running)
            if not ready:
                continue
            conn, _ = listener.accept()
            with conn:
                _serve_one(listener, conn, running)
    except _Stop as stop:
        print(f"magcal commands: {stop}: stopped", file=sys.stderr, flush=True)
        return 0
    finally:
        listener.close()
        try:
            path.unlink()
        except OSError:
            pass


def main(argv=None) -> int:
    import argparse  # only the server's own start needs it
    parser = argparse.ArgumentParser(prog="python -m services.up_commands",
                                     description="magcal up's command server (started by magcal up)")
    parser.add_argument("--home", required=True, help="the store's root folder")
    args = parser.parse_args(argv)
    return serve_commands(args.home)


if __name__ == "__main__":
    raise SystemExit(main())
