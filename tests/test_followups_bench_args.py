"""``python -m bench NAME --no-magyc`` passes the option on (it used to forward only --quick):
every option reaches the benchmarks whose module names it, with its value; ``--quick`` reaches
all; an option none of them takes is refused instead of dropped."""

from __future__ import annotations

import importlib.util
import json
import sys

import pytest

import bench.__main__ as bench_main
import bench.bench_api
import bench.bench_models
import bench.bench_up

PROBE = '''
import json, pathlib
def main(argv=None):
    """A benchmark that takes "--no-magyc" and "--rows" and records what it was given."""
    pathlib.Path(OUT).write_text(json.dumps(list(argv)))
    return {"argv": list(argv)}
'''


@pytest.fixture
def probe(tmp_path, monkeypatch):
    """A benchmark module ``bench.bench_probe`` (a real file) next to the real ones."""
    path = tmp_path / "bench_probe.py"
    out = tmp_path / "argv.json"
    path.write_text(f"OUT = {str(out)!r}\n" + PROBE)
    spec = importlib.util.spec_from_file_location("bench.bench_probe", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    monkeypatch.setitem(sys.modules, "bench.bench_probe", module)
    monkeypatch.setattr(bench_main, "BENCHMARKS", bench_main.BENCHMARKS + ("probe",))
    monkeypatch.chdir(tmp_path)
    yield out
    (bench_main.pathlib.Path(bench_main.__file__).parent / "out" / "probe.json").unlink(missing_ok=True)


def test_the_options_reach_the_benchmark(probe):
    assert bench_main.main(["probe", "--no-magyc", "--quick", "--rows", "1000"]) == 0
    assert json.loads(probe.read_text()) == ["--no-magyc", "--quick", "--rows", "1000"]


def test_an_option_no_benchmark_takes_is_refused(probe, capsys):
    assert bench_main.main(["probe", "--duration", "5"]) == 2
    assert "--duration is taken by none of: probe" in capsys.readouterr().err
    assert not probe.exists()


def test_each_real_benchmark_gets_only_what_it_takes():
    names, options = bench_main.split_arguments(["models", "api", "--no-magyc", "--duration", "5", "--quick"])
    assert names == ["models", "api"] and options == [["--no-magyc"], ["--duration", "5"], ["--quick"]]
    assert bench_main.options_for(bench.bench_models, options) == ["--no-magyc", "--quick"]
    assert bench_main.options_for(bench.bench_api, options) == ["--duration", "5", "--quick"]
    assert bench_main.options_for(bench.bench_up, options) == ["--quick"]
