"""Issue 17: the vehicle client can be told the lowest calibration level it accepts; a
spin-level document is then refused and the cached coefficients stay in use (stub server on
loopback, documents signed with the test-vector key)."""

from __future__ import annotations

import pytest

from test_client_stub import _assert_kept, _bytes, primed, signed, stub  # noqa: F401  (fixtures)
from vehicle.client import VehicleClient, main


def test_a_level_below_the_lowest_accepted_is_refused(stub, signed, vectors, tmp_path):  # noqa: F811
    client = VehicleClient(stub.url, "AUV-01", "tok", vectors["public_key_pem"], tmp_path, timeout_s=2,
                           min_level="swing")
    stub.serve(200, _bytes(signed()), ETag='"v7"')  # no level: the whole method, accepted
    assert (client.sync().status, client.cache.load()[0].document["version"]) == ("updated", 7)
    stub.serve(200, _bytes(signed(level="spin", version=8)))
    _assert_kept(client.sync(), "level is 'spin', below the lowest level this vehicle accepts ('swing')")
    stub.serve(200, _bytes(signed(level="swing", version=9)))
    assert (client.sync().status, client.sync().version) == ("updated", 9)


def test_without_a_lowest_level_a_spin_document_is_applied(primed, stub, signed):  # noqa: F811
    stub.serve(200, _bytes(signed(level="spin", version=8)))
    r = primed.sync()
    assert (r.status, r.version) == ("updated", 8) and r.document["level"] == "spin"


def test_an_unknown_level_is_refused(primed, stub, signed):  # noqa: F811
    stub.serve(200, _bytes(signed(level="magic", version=8)))
    _assert_kept(primed.sync(), "level 'magic' is not one of spin, backstep, swing")


def test_an_unknown_lowest_level_is_a_clear_error(vectors, tmp_path):
    with pytest.raises(ValueError, match="min_level must be one of spin, backstep, swing, got 'best'"):
        VehicleClient("http://127.0.0.1:9", "AUV-01", "tok", vectors["public_key_pem"], tmp_path, min_level="best")
    with pytest.raises(SystemExit):  # argparse refuses it in one line
        main(["--url", "http://127.0.0.1:9", "--vehicle", "AUV-01", "--token", "tok", "--public-key",
              str(tmp_path / "k.pem"), "--cache", str(tmp_path), "--min-level", "best"])


def test_a_document_for_another_sensor_is_refused(stub, signed, vectors, tmp_path):  # noqa: F811
    client = VehicleClient(stub.url, "AUV-01", "tok", vectors["public_key_pem"], tmp_path, timeout_s=2,
                           sensor_id="mag-a")
    stub.serve(200, _bytes(signed(sensor_id="mag-a")), ETag='"v7"')
    assert client.sync().status == "updated"
    stub.serve(200, _bytes(signed(sensor_id="mag-b", version=8)))
    _assert_kept(client.sync(), "the document is for magnetometer 'mag-b', not 'mag-a'")
    stub.serve(200, _bytes(signed(version=9)))  # no sensor_id: the default sensor, not ours
    _assert_kept(client.sync(), "for magnetometer 'default'")
