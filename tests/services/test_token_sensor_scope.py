"""Tokens' scope per sensor (issue 17): ``magcal token create --role vehicle --vehicle V --sensor ID``
makes a token that fetches only ``/coefficients…?sensor=ID`` (403 with a one-line reason for
another sensor or none), over real HTTP to a real uvicorn; a token without a sensor keeps the
whole vehicle."""

from __future__ import annotations

import json

import httpx
import pytest

from service_helpers import magcal, one_line_error
from storage.store import Store

LATEST = "/v1/vehicles/AUV-01/coefficients/latest"


def _token(home, tmp_path, name, *extra) -> dict:
    out = tmp_path / name
    proc = magcal("token", "create", "--role", "vehicle", "--vehicle", "AUV-01", *extra, "--output", out, "--json",
                  home=home, check=0)
    return dict(json.loads(proc.stdout), secret=out.read_text().strip())


@pytest.fixture(scope="module")
def scoped(live, tmp_path_factory):
    seed, srv = live
    tmp = tmp_path_factory.mktemp("sensor-tokens")
    tokens = {"default": _token(seed.home, tmp, "default", "--sensor", "default"),
              "other": _token(seed.home, tmp, "other", "--sensor", "rm3100-b"),
              "whole": _token(seed.home, tmp, "whole")}
    with httpx.Client(base_url=srv.url, timeout=30) as http:
        yield seed, tokens, http


def _get(http, tokens, who, path, **params):
    return http.get(path, params=params, headers={"Authorization": f"Bearer {tokens[who]['secret']}"})


def test_the_store_and_its_snapshot_carry_the_sensor(scoped):
    seed, tokens, _ = scoped
    store = Store.open(seed.home)
    snapshot = store.tokens.read_snapshot()["tokens"]
    by_id = {e["token_id"]: e for e in snapshot.values()}
    assert by_id[tokens["default"]["token_id"]] == {"token_id": tokens["default"]["token_id"], "role": "vehicle",
                                                    "vehicle_id": "AUV-01", "sensor_id": "default"}
    assert "sensor_id" not in by_id[tokens["whole"]["token_id"]]  # a whole-vehicle token: the snapshot as before
    listed = {t["token_id"]: t for t in store.tokens.list()}
    assert listed[tokens["other"]["token_id"]]["sensor_id"] == "rm3100-b"
    assert listed[tokens["whole"]["token_id"]]["sensor_id"] is None
    assert tokens["default"]["sensor_id"] == "default" and tokens["whole"]["sensor_id"] is None
    assert magcal("store", "check", home=seed.home).returncode == 0  # catalog and snapshot agree


def test_a_sensor_token_reads_only_its_sensor(scoped):
    _, tokens, http = scoped
    ok = _get(http, tokens, "default", LATEST, sensor="default")
    assert ok.status_code == 200 and ok.json() == _get(http, tokens, "whole", LATEST).json()  # the same document
    for params in ({}, {"sensor": "rm3100-b"}):
        refused = _get(http, tokens, "default", LATEST, **params)
        assert refused.status_code == 403, params
        detail = refused.json()["detail"]
        assert "magnetometer default" in detail and "\n" not in detail, detail
    assert "?sensor=default" in _get(http, tokens, "default", LATEST).json()["detail"]
    # A given version: its own sensor's only, and only asked with ?sensor.
    assert _get(http, tokens, "default", "/v1/vehicles/AUV-01/coefficients/2", sensor="default").status_code == 200
    assert _get(http, tokens, "default", "/v1/vehicles/AUV-01/coefficients/2").status_code == 403
    # A token for a sensor that has no published version passes the scope and finds nothing.
    assert _get(http, tokens, "other", LATEST, sensor="rm3100-b").status_code == 404
    assert _get(http, tokens, "other", LATEST, sensor="default").status_code == 403
    assert _get(http, tokens, "other", "/v1/vehicles/AUV-01/coefficients/2", sensor="rm3100-b").status_code == 404
    # Never another vehicle, sensor or not.
    assert _get(http, tokens, "default", "/v1/vehicles/AUV-02/coefficients/latest", sensor="default").status_code == 403


def test_a_token_without_a_sensor_keeps_the_whole_vehicle(scoped):
    _, tokens, http = scoped
    assert _get(http, tokens, "whole", LATEST).status_code == 200
    assert _get(http, tokens, "whole", LATEST, sensor="default").status_code == 200
    assert _get(http, tokens, "whole", LATEST, sensor="rm3100-b").status_code == 404  # no such sensor's version
    assert _get(http, tokens, "whole", "/v1/vehicles/AUV-01/coefficients/1").status_code == 200


def test_the_cli_refuses_a_sensor_where_it_has_no_meaning(scoped, tmp_path):
    seed, _, _ = scoped
    err = one_line_error(magcal("token", "create", "--role", "engineer", "--sensor", "default", home=seed.home))
    assert "only a vehicle token may be limited to a sensor" in err
    err = one_line_error(magcal("token", "create", "--role", "vehicle", "--vehicle", "AUV-01", "--sensor", "no good",
                                home=seed.home))
    assert "sensor" in err
    assert not (tmp_path / "never").exists()
