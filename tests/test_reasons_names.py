"""Issue 14 item 5 (part): names declared once — trial kinds and models by calibration, statuses
and roles by storage, id patterns by storage.paths — and every other declaration derived from them.

The CLI's parser keeps its choices as literals so that ``magcal --help`` imports neither numpy
nor DuckDB; this test holds them to the enums.
"""

from __future__ import annotations

import io
import tokenize
import typing
from pathlib import Path

from calibration.names import CALIBRATION_KINDS, LEVELS, MODELS, TRIAL_KINDS, ModelName, TrialKind
from storage import paths
from storage.names import RUN_STATUSES, TOKEN_ROLES, VERSION_STATUSES, RunStatus, TokenRole, VersionStatus

REPO = Path(__file__).resolve().parents[1]


def _choices(parser, *path) -> dict:
    """{option: choices} of a (sub)command of the magcal parser."""
    import argparse
    for name in path:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[name]
    return {o: a.choices for a in parser._actions for o in a.option_strings if a.choices}


def test_enums_are_the_tuples():
    assert TRIAL_KINDS == tuple(TrialKind) == ("calibration", "out_and_back", "validation", "mission")
    assert CALIBRATION_KINDS == TRIAL_KINDS[:3]
    assert MODELS == tuple(ModelName) == ("axis-aligned", "full")
    assert VERSION_STATUSES == tuple(VersionStatus) and RUN_STATUSES == tuple(RunStatus)
    assert TOKEN_ROLES == tuple(TokenRole)


def test_every_layer_uses_the_one_declaration():
    from calibration.method import MODEL_CHOICES
    from config.settings import MagcalSettings
    from services import auth, schemas
    from services.cli import build_parser
    from storage.repositories import runs, tokens

    assert (runs.RUN_STATUSES, tokens.TOKEN_ROLES) == (RUN_STATUSES, TOKEN_ROLES)
    assert auth.ROLES == TOKEN_ROLES
    assert typing.get_args(schemas.RunStatus) == RUN_STATUSES
    assert typing.get_args(schemas.VersionStatus) == VERSION_STATUSES
    assert typing.get_args(schemas.Role) == TOKEN_ROLES
    assert typing.get_args(schemas.TrialKind) == TRIAL_KINDS
    assert typing.get_args(MagcalSettings.model_fields["models"].annotation) == MODEL_CHOICES == ("both", *MODELS)
    for name in ("VEHICLE_ID_PATTERN", "TRIAL_ID_PATTERN", "RUN_ID_PATTERN", "TOKEN_ID_PATTERN"):
        assert getattr(schemas, name) == f"^{getattr(paths, name).pattern}$", name
    parser = build_parser()
    assert tuple(_choices(parser, "ingest")["--kind"]) == TRIAL_KINDS
    assert tuple(_choices(parser, "trials")["--kind"]) == TRIAL_KINDS
    assert tuple(_choices(parser, "runs")["--status"]) == RUN_STATUSES
    assert set(_choices(parser, "token", "create")["--role"]) == set(TOKEN_ROLES)
    assert tuple(_choices(parser, "calibrate")["--level"]) == LEVELS
    assert tuple(_choices(parser, "min-level")["--set"]) == LEVELS


def test_no_model_name_literal_outside_its_declaration():
    """``"full"`` and ``"axis-aligned"`` as code literals only in calibration/names.py (the
    vehicle's standard-library copy in vehicle/ stays on purpose; ``magcal simulate``'s scenario
    ``axis-aligned`` is a scenario's name)."""
    found = []
    for folder in ("calibration", "storage", "pipelines", "services", "reports"):
        for path in sorted((REPO / folder).rglob("*.py")):
            if path.name == "names.py":
                continue
            for tok in tokenize.generate_tokens(io.StringIO(path.read_text()).readline):
                scenario = path.relative_to(REPO).as_posix() == "services/cli/parser.py" and tok.string == '"axis-aligned"'  # a simulation scenario
                if tok.type == tokenize.STRING and tok.string in ('"full"', "'full'", '"axis-aligned"') and not scenario:
                    found.append(f"{path.relative_to(REPO)}:{tok.start[0]}")
    assert found == []
