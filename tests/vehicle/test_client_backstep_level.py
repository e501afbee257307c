"""Issue 17: the vehicle client orders the levels spin < backstep < swing — told ``backstep``
it refuses a spin-level document and applies a backstep-level one; told ``swing`` it refuses a
backstep-level one and keeps its cache (stub server on loopback, test-vector key)."""

from __future__ import annotations

from test_client_stub import _assert_kept, _bytes, primed, signed, stub  # noqa: F401  (fixtures)
from vehicle.client import VehicleClient


def test_backstep_sits_between_spin_and_swing(stub, signed, vectors, tmp_path):  # noqa: F811
    at_least_backstep = VehicleClient(stub.url, "AUV-01", "tok", vectors["public_key_pem"], tmp_path / "a",
                                      timeout_s=2, min_level="backstep")
    stub.serve(200, _bytes(signed(level="backstep", version=7)))
    assert (at_least_backstep.sync().status, at_least_backstep.cache.load()[0].document["level"]) == (
        "updated", "backstep")
    stub.serve(200, _bytes(signed(level="spin", version=8)))
    _assert_kept(at_least_backstep.sync(), "level is 'spin', below the lowest level this vehicle accepts ('backstep')")
    at_least_swing = VehicleClient(stub.url, "AUV-01", "tok", vectors["public_key_pem"], tmp_path / "b",
                                   timeout_s=2, min_level="swing")
    stub.serve(200, _bytes(signed(level="swing", version=7)))
    assert at_least_swing.sync().status == "updated"
    stub.serve(200, _bytes(signed(level="backstep", version=10)))
    _assert_kept(at_least_swing.sync(), "level is 'backstep', below the lowest level this vehicle accepts ('swing')")
