"""Issue 26 item 6: every refusal outside the numerics is an exception type with a stable
``code``, and the CLI tells each in one line, exit 2, no traceback — a coded type of the project
is never taken for "a bug: please report it", whatever its base class.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest
from service_helpers import magcal, one_line_error

from services.cli import exits as cli_common

REPO = Path(__file__).resolve().parents[2]
PRODUCT = cli_common.PROJECT_PACKAGES


def coded_exception_types() -> list[tuple[str, str]]:
    """(module, class) of every class of the product code whose body sets ``code = …``."""
    found = []
    for package in PRODUCT:
        for path in sorted((REPO / package).rglob("*.py")):
            tree = ast.parse(path.read_text())
            module = ".".join(path.relative_to(REPO).with_suffix("").parts)
            for node in ast.walk(tree):
                if isinstance(node, ast.ClassDef) and any(
                        isinstance(stmt, ast.Assign) and any(getattr(t, "id", None) == "code" for t in stmt.targets)
                        for stmt in node.body):
                    found.append((module, node.name))
    return found


def test_the_scan_finds_the_error_types():
    names = {name for _, name in coded_exception_types()}
    assert {"UnknownVehicleError", "StoreError", "IngestError", "ApplyOutputError", "KeyFormatError",
            "ClientSettingError", "CalibrationRequestError", "CliError"} <= names, names


@pytest.mark.parametrize("module, name", coded_exception_types())
def test_every_coded_error_type_is_a_refusal_not_a_bug(module, name):
    cls = getattr(importlib.import_module(module), name)
    assert issubclass(cls, Exception), f"{module}.{name} sets a code but is no exception"
    assert isinstance(cls.code, str) and cls.code, f"{module}.{name}.code"
    error = cls.__new__(cls)  # the type is what counts, not the arguments its __init__ wants
    assert cli_common.is_expected(error), f"{module}.{name} would be told as a bug"


def test_a_bug_is_still_a_bug():
    assert not cli_common.is_expected(KeyError("x")) and not cli_common.is_expected(IndexError(1))
    assert not cli_common.is_expected(AttributeError("x")) and not cli_common.is_expected(RuntimeError("x"))


@pytest.mark.parametrize("make", [
    lambda: __import__("fleet.apply", fromlist=["x"]).ApplyOutputError("output out.txt must end in .csv or "
                                                                           ".parquet", output="out.txt"),
    lambda: __import__("storage.errors", fromlist=["x"]).UnknownVehicleError("no vehicle AUV-1 in the store at /s "
                                                                             "(did you mean AUV-01?)",
                                                                             vehicle_id="AUV-1", suggestion="AUV-01"),
    lambda: __import__("vehicle.client", fromlist=["x"]).VerificationError("bad signature"),
    lambda: __import__("services.signing", fromlist=["x"]).KeyFormatError("the public key is not an Ed25519 key"),
])
def test_error_exit_tells_a_coded_refusal_in_one_line(capsys, make):
    error = make()
    assert cli_common.error_exit(error, verbose=False) == cli_common.EXIT_USAGE
    err = capsys.readouterr().err
    assert err == f"magcal: error: {error}\n", err


def test_apply_refuses_what_it_cannot_write_in_one_line(seeded, tmp_path):
    validation = seeded.files["validation"]
    line = one_line_error(magcal("apply", "--vehicle", "AUV-01", validation, "-o", tmp_path / "out.txt",
                                 home=seeded.home))
    assert line == f"magcal: error: output {tmp_path / 'out.txt'} must end in .csv or .parquet"
    line = one_line_error(magcal("apply", "--vehicle", "AUV-01", validation, "-o", validation, home=seeded.home))
    assert line == "magcal: error: the output must be another file than the input"
    line = one_line_error(magcal("apply", "--vehicle", "AUV-01", validation, "-o", tmp_path / "out.csv",
                                 "--compass", "1", home=seeded.home))
    assert "--compass applies only to ArduPilot .BIN and .tlog logs" in line
    assert not (tmp_path / "out.csv").exists() and not (tmp_path / "out.txt").exists()
