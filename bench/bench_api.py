"""Benchmark of the vehicles' hot path: latest-coefficient fetches by 200 vehicles at once.

    python bench/bench_api.py [--vehicles 200] [--duration 10] [--workers 1 2] [--quick]

A temporary store with N vehicles, each with a published document and its own vehicle token,
is served by ``services.server`` (the real app, uvloop + httptools, as ``magcal serve``); a
bare FastAPI app returning a constant runs in a second uvicorn process with the same flags
(the floor). The load is ``wrk`` on loopback (``apt-get install wrk``) with a Lua script that
rotates the N vehicles' paths and tokens over N concurrent connections — for the 200 path, and
for the 304 path (each request sends its vehicle's current ETag) — time-bounded per case, twice:
*saturated* (every connection sends its next request at once: the throughput, with latency set
by the queue, ~N / rate) and *paced* (each vehicle polls again --poll-ms after its answer, as
vehicles in the field do: the latency a vehicle sees at a load below capacity); if
wrk is missing, asyncio httpx clients in several processes (``--client-processes``, bounded
in count and time) stand in — one Python client process tops out near a hundred requests a
second, below what the server answers. Reported: req/s, p50 and p99 latency, and the ratios to
the floor. Access logs are off in both servers (same flags); both share the 2 cores with the
load generator.

The PostgreSQL-vs-DuckDB ratio is claimed only when the load generator was not the bottleneck:
when the bare floor, measured by the same generator, answered at least ``NOT_THE_BOTTLENECK``
times the faster backend's rate (the generator could send more than either backend took).
Otherwise the ratio is printed as not claimed, with the figures that say why.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: The floor must answer this many times the faster backend's rate for the backends' ratio to
#: be a property of the servers, not of the load generator.
NOT_THE_BOTTLENECK = 1.15


def bare_app():
    """The floor: a bare FastAPI async endpoint returning a constant (uvicorn --factory)."""
    from fastapi import FastAPI

    app = FastAPI()

    @app.get("/v1/vehicles/{vehicle_id}/coefficients/latest")
    async def constant(vehicle_id: str):
        return {"ok": True}

    return app


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(home: Path, catalog_url: str | None = None) -> dict:
    env = dict(os.environ, MAGCAL_HOME=str(home))
    env.pop("MAGCAL_CATALOG_URL", None)
    if catalog_url is not None:
        env["MAGCAL_CATALOG_URL"] = catalog_url
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _wait(url: str, proc, timeout: float = 60.0) -> None:
    import httpx
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}")
        try:
            httpx.get(url, timeout=1)
            return
        except httpx.HTTPError:
            time.sleep(0.1)
    raise RuntimeError(f"{url} did not answer within {timeout} s")


def start_real(home: Path, workers: int, catalog_url: str | None = None):
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "services.server", "--home", str(home), "--host", "127.0.0.1",
                             "--port", str(port), "--workers", str(workers), "--no-access-log"],
                            cwd=REPO, env=_env(home, catalog_url), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    _wait(f"http://127.0.0.1:{port}/healthz", proc)
    return proc, port


def start_bare(home: Path, workers: int):
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "uvicorn", "--factory", "bench.bench_api:bare_app",
                             "--host", "127.0.0.1", "--port", str(port), "--workers", str(workers),
                             "--loop", "uvloop", "--http", "httptools", "--no-access-log", "--log-level", "warning",
                             "--no-server-header"],
                            cwd=REPO, env=_env(home), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _wait(f"http://127.0.0.1:{port}/v1/vehicles/x/coefficients/latest", proc)
    return proc, port


def stop(proc) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def seed(home: Path, n: int, catalog_url: str | None = None) -> list[dict]:
    """N vehicles with a published docs/coefficient-document.md-shaped document and a vehicle token each."""
    sys.path.insert(0, str(REPO))
    from storage.store import Store

    store = Store.open(home, catalog_url=catalog_url)
    vehicles = []
    for i in range(n):
        vid = f"AUV-{i:03d}"
        doc = {"model": "axis-aligned", "bias": [-1865.0 + i, 1385.0, -5171.0], "scale": [0.19947, 0.09181, 0.26142],
               "swing_rad": {"A": 0.14199, "B": -0.01101, "C": 0.01071, "D": 0.0061, "E": 0.05528},
               "gps_delay_s": 2.0,
               "reference_field": {"model": "IGRF-14", "lat_deg": 36.61, "lon_deg": 49.79, "date": "2021-06-01",
                                   "north_nT": 27338, "east_nT": 2502, "down_nT": 40289, "horizontal_nT": 27452,
                                   "total_nT": 48752, "declination_deg": 5.23, "inclination_deg": 55.73},
               "quality": {"sphere_residual_nT": 52.1, "backstep_passes": 3, "backstep_final_step_nT": 4.2,
                           "swing_residual_deg": 0.6, "validation_heading_rms_deg": 0.9, "gates_passed": True},
               "trials": {"calibration": "t_0123456789abcdef", "out_and_back": "t_fedcba9876543210"}}
        store.versions.add(vid, doc, status="published")
        _, secret = store.tokens.create("vehicle", vehicle_id=vid)
        vehicles.append({"vehicle_id": vid, "token": secret})
    return vehicles


def fetch_etags(port: int, vehicles: list[dict]) -> None:
    import httpx
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10) as http:
        for v in vehicles:
            r = http.get(f"/v1/vehicles/{v['vehicle_id']}/coefficients/latest",
                         headers={"Authorization": f"Bearer {v['token']}"})
            r.raise_for_status()
            v["etag"] = r.headers["etag"]
            v["bytes"] = len(r.content)
            assert http.get(f"/v1/vehicles/{v['vehicle_id']}/coefficients/latest",
                            headers={"Authorization": f"Bearer {v['token']}",
                                     "If-None-Match": v["etag"]}).status_code == 304


LUA = """
local paths = {%(paths)s}
local tokens = {%(tokens)s}
local etags = {%(etags)s}
local n = #paths
local counter = 0
local offset = 0
setup = function(thread)
  thread:set("offset", counter * 37)
  counter = counter + 1
end
request = function()
  offset = (offset %% n) + 1
  local h = {["Authorization"] = "Bearer " .. tokens[offset]}
  if #etags > 0 then h["If-None-Match"] = etags[offset] end
  return wrk.format("GET", paths[offset], h)
end
%(delay)s
"""


def _lua_list(values) -> str:
    return ", ".join(json.dumps(v) for v in values)


def _ms(text: str) -> float:
    m = re.match(r"([\d.]+)(us|ms|s)", text)
    value, unit = float(m.group(1)), m.group(2)
    return value / 1000 if unit == "us" else value * 1000 if unit == "s" else value


def run_wrk(port: int, vehicles: list[dict], *, etags: bool, duration: float, connections: int, tmp: Path,
            poll_ms: float | None = None) -> dict:
    script = tmp / ("etag.lua" if etags else "plain.lua")
    script.write_text(LUA % {
        "delay": "" if poll_ms is None else f"delay = function() return {poll_ms:g} end",
        "paths": _lua_list(f"/v1/vehicles/{v['vehicle_id']}/coefficients/latest" for v in vehicles),
        "tokens": _lua_list(v["token"] for v in vehicles),
        "etags": _lua_list(v["etag"] for v in vehicles) if etags else ""})
    cmd = ["wrk", "-t", "2", "-c", str(connections), "-d", f"{duration:g}s", "--latency", "--timeout", "5s",
           "-s", str(script), f"http://127.0.0.1:{port}"]
    subprocess.run(cmd[:-1] + ["-d", "2s", cmd[-1]], capture_output=True, timeout=duration + 30)  # warm-up
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=duration + 30).stdout
    rps = float(re.search(r"Requests/sec:\s+([\d.]+)", out).group(1))
    lat = dict(re.findall(r"^\s+(50|75|90|99)%\s+(\S+)", out, re.M))
    total = int(re.search(r"(\d+) requests in", out).group(1))
    bad = re.search(r"Non-2xx or 3xx responses: (\d+)", out)
    errors = re.search(r"Socket errors: (.*)", out)
    return {"rps": rps, "p50_ms": _ms(lat["50"]), "p99_ms": _ms(lat["99"]), "requests": total,
            "non_2xx_3xx": int(bad.group(1)) if bad else 0, "socket_errors": errors.group(1) if errors else None,
            "tool": "wrk"}


def _httpx_share(port, vehicles, etags, duration, connections, max_requests) -> dict:
    """One client process's share of the load (run in a worker process): its raw figures."""
    return asyncio.run(_httpx_load(port, vehicles, etags, duration, connections, max_requests, raw=True))


def httpx_processes_load(port, vehicles, etags, duration, connections, processes, max_requests=50_000) -> dict:
    """The httpx load from ``processes`` client processes, each with its share of the connections
    and vehicles; the same figures as wrk's."""
    from concurrent.futures import ProcessPoolExecutor

    processes = max(1, min(processes, connections))
    with ProcessPoolExecutor(processes) as pool:
        shares = [pool.submit(_httpx_share, port, vehicles[k::processes], etags, duration,
                              len(range(k, connections, processes)), max_requests // processes)
                  for k in range(processes)]
        parts = [f.result() for f in shares]
    latencies = sorted(x for part in parts for x in part["latencies"])
    statuses: dict = {}
    for part in parts:
        for code, count in part["statuses"].items():
            statuses[code] = statuses.get(code, 0) + count
    q = lambda p: latencies[min(len(latencies) - 1, int(p * len(latencies)))] * 1000  # noqa: E731
    return {"rps": len(latencies) / max(part["elapsed_s"] for part in parts), "p50_ms": q(0.50), "p99_ms": q(0.99),
            "requests": len(latencies), "statuses": statuses, "tool": f"httpx in {processes} processes"}


async def _httpx_load(port, vehicles, etags, duration, connections, max_requests, raw=False) -> dict:
    import httpx
    latencies, statuses = [], {}
    deadline = time.monotonic() + duration
    limits = httpx.Limits(max_connections=connections, max_keepalive_connections=connections)
    async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", limits=limits, timeout=10) as http:
        async def worker(i):
            while time.monotonic() < deadline and len(latencies) < max_requests:
                v = vehicles[i % len(vehicles)]
                i += connections
                headers = {"Authorization": f"Bearer {v['token']}"}
                if etags:
                    headers["If-None-Match"] = v["etag"]
                t = time.perf_counter()
                r = await http.get(f"/v1/vehicles/{v['vehicle_id']}/coefficients/latest", headers=headers)
                latencies.append(time.perf_counter() - t)
                statuses[r.status_code] = statuses.get(r.status_code, 0) + 1
        t0 = time.perf_counter()
        await asyncio.gather(*(worker(i) for i in range(connections)))
        elapsed = time.perf_counter() - t0
    if raw:
        return {"latencies": latencies, "statuses": statuses, "elapsed_s": elapsed}
    latencies.sort()
    q = lambda p: latencies[min(len(latencies) - 1, int(p * len(latencies)))] * 1000  # noqa: E731
    return {"rps": len(latencies) / elapsed, "p50_ms": q(0.50), "p99_ms": q(0.99), "requests": len(latencies),
            "statuses": statuses, "tool": "httpx"}


#: Client processes of the httpx load when wrk is missing (--client-processes).
CLIENT_PROCESSES = [4]


def measure(port, vehicles, *, etags, duration, connections, tmp, poll_ms=None) -> dict:
    if shutil.which("wrk"):
        return run_wrk(port, vehicles, etags=etags, duration=duration, connections=connections, tmp=tmp,
                       poll_ms=poll_ms)
    if poll_ms is not None:
        return {"skipped": "paced polling needs wrk"}
    return httpx_processes_load(port, vehicles, etags, duration, connections, CLIENT_PROCESSES[0])


def backend_ratio(floor_rps: float, rps: dict) -> tuple[float | None, str]:
    """(other backend's 200-path rate over the first's, or None when not claimed; why) for ``rps``
    = {backend: req/s} in the order run, with ``floor_rps`` the bare floor by the same generator."""
    first, *others = rps
    fastest = max(rps.values())
    if floor_rps < NOT_THE_BOTTLENECK * fastest:
        return None, (f"not claimed: the bare floor answered {floor_rps:.0f} req/s, under {NOT_THE_BOTTLENECK:g}x the "
                      f"faster backend's {fastest:.0f} req/s — the load generator, not the catalog, set the rate")
    ratio = rps[others[0]] / rps[first]
    return ratio, (f"{others[0]} / {first} = {ratio:.2f} (floor {floor_rps:.0f} req/s, "
                   f"{floor_rps / fastest:.2f}x the faster)")


def _run_cases(home: Path, vehicles: list[dict], args, duration: float, tmp: Path, catalog_url: str | None,
               with_bare: bool) -> dict:
    """Every case for each worker count on one store (one catalog backend)."""
    cases = {}
    for workers in args.workers:
        case = {}
        pace = dict(duration=duration, connections=args.vehicles, tmp=tmp, poll_ms=args.poll_ms)
        if with_bare:
            proc, port = start_bare(home, workers)
            try:
                case["bare"] = measure(port, vehicles, etags=False, duration=duration, connections=args.vehicles,
                                       tmp=tmp)
                case["bare_paced"] = measure(port, vehicles, etags=False, **pace)
            finally:
                stop(proc)
        proc, port = start_real(home, workers, catalog_url)
        try:
            fetch_etags(port, vehicles)
            case["latest_200"] = measure(port, vehicles, etags=False, duration=duration,
                                         connections=args.vehicles, tmp=tmp)
            case["latest_304"] = measure(port, vehicles, etags=True, duration=duration,
                                         connections=args.vehicles, tmp=tmp)
            case["latest_200_paced"] = measure(port, vehicles, etags=False, **pace)
            case["latest_304_paced"] = measure(port, vehicles, etags=True, **pace)
        finally:
            stop(proc)
        case["document_bytes"] = vehicles[0]["bytes"]
        cases[f"{workers}_worker" + ("s" if workers > 1 else "")] = case
    return cases


def _print_cases(backend: str, cases: dict) -> None:
    for label, case in cases.items():
        for name in ("bare", "latest_200", "latest_304", "bare_paced", "latest_200_paced", "latest_304_paced"):
            c = case.get(name)
            if not c or "rps" not in c:
                continue
            print(f"{backend:8s} {label} {name:16s} {c['rps']:8.0f} req/s  p50 {c['p50_ms']:6.2f} ms  "
                  f"p99 {c['p99_ms']:6.2f} ms  ({c['requests']} requests, non-2xx/3xx {c.get('non_2xx_3xx', 0)})",
                  flush=True)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicles", type=int, default=200)
    p.add_argument("--duration", type=float, default=10.0, help="seconds per case (≤ 30)")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--poll-ms", type=float, default=250.0,
                   help="paced cases: each vehicle polls every this many ms after its answer [default 250]")
    p.add_argument("--backends", nargs="+", choices=["duckdb", "postgres"], default=["duckdb", "postgres"],
                   help="catalog backends to serve from (postgres: a throw-away cluster started here) "
                        "[default both]")
    p.add_argument("--client-processes", type=int, default=CLIENT_PROCESSES[0],
                   help="httpx client processes when wrk is missing [default 4]")
    p.add_argument("--quick", action="store_true", help="small smoke run")
    args = p.parse_args(argv)
    CLIENT_PROCESSES[0] = args.client_processes
    if args.quick:
        args.vehicles, args.duration, args.workers = 20, 1.0, [1]
    duration = min(args.duration, 30.0)
    result = {"vehicles": args.vehicles, "connections": args.vehicles, "duration_s": duration,
              "load_generator": "wrk" if shutil.which("wrk") else f"httpx in {args.client_processes} processes",
              "cpus": os.cpu_count(), "cases": {},
              "backends": {}}
    with tempfile.TemporaryDirectory(prefix="magcal-bench-api-") as tmp, contextlib.ExitStack() as stack:
        tmp = Path(tmp)
        for backend in args.backends:
            catalog_url = None
            if backend == "postgres":
                sys.path.insert(0, str(REPO))
                from tests.deploy.processes import postgres_server

                server = stack.enter_context(postgres_server(tmp / "pg"))
                catalog_url = server.replace("postgresql+asyncpg://", "postgresql://", 1)
            home = tmp / f"home-{backend}"
            t0 = time.perf_counter()
            vehicles = seed(home, args.vehicles, catalog_url)
            print(f"{backend}: seeded {args.vehicles} vehicles in {time.perf_counter() - t0:.1f} s", flush=True)
            cases = _run_cases(home, vehicles, args, duration, tmp, catalog_url, with_bare=backend == args.backends[0])
            _print_cases(backend, cases)
            result["backends"][backend] = cases
        # The floor (a bare FastAPI constant) ran once, beside the first backend's cases.
        first = result["backends"][args.backends[0]]
        result["cases"] = first
        for label, case in first.items():
            bare = case["bare"]["rps"]
            case["floor_over_200"] = bare / case["latest_200"]["rps"]
            case["floor_over_304"] = bare / case["latest_304"]["rps"]
            print(f"{label} floor/200 = {case['floor_over_200']:.2f}x, floor/304 = {case['floor_over_304']:.2f}x "
                  f"({args.backends[0]})", flush=True)
            for backend in args.backends[1:]:
                rps = {b: result["backends"][b][label]["latest_200"]["rps"] for b in (args.backends[0], backend)}
                ratio, why = backend_ratio(bare, rps)
                case[f"{backend}_over_{args.backends[0]}_200"] = ratio
                print(f"{label} 200 path req/s {why}", flush=True)
    return result


if __name__ == "__main__":
    out = main()
    (REPO / "bench" / "out").mkdir(exist_ok=True)
    (REPO / "bench" / "out" / "api.json").write_text(json.dumps(out, indent=1))
