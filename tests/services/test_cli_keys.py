"""`magcal keys` and `magcal vehicle-sync`, through the installed script."""

import json

from cryptography.hazmat.primitives import serialization

from storage.store import Store
from service_helpers import magcal, one_line_error


def test_keys_public_prints_the_servers_public_key(tmp_path):
    home = tmp_path / "store"
    Store.open(home)  # `keys public` reads a store's key; it invents no store
    first = magcal("keys", "public", "--json", home=home, check=0)
    again = magcal("keys", "public", "--json", home=home, check=0)
    a, b = json.loads(first.stdout), json.loads(again.stdout)
    assert a == b  # the key is created once, then reused
    key = serialization.load_pem_public_key(a["public_key_pem"].encode())
    assert len(key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)) == 32
    assert (home / "keys" / "signing.pem").stat().st_mode & 0o077 == 0


def test_keys_create_refuses_to_overwrite(tmp_path):
    path = tmp_path / "signing.pem"
    magcal("keys", "create", path, home=tmp_path, check=0)
    before = path.read_bytes()
    one_line_error(magcal("keys", "create", path, home=tmp_path))
    assert path.read_bytes() == before


def test_vehicle_sync_without_a_server_says_why(tmp_path):
    home = tmp_path / "store"
    Store.open(home)
    pem = tmp_path / "public.pem"
    pem.write_text(json.loads(magcal("keys", "public", "--json", home=home, check=0).stdout)["public_key_pem"])
    proc = magcal("vehicle-sync", "--url", "http://127.0.0.1:9", "--vehicle", "AUV-01", "--token", "mc_x",
                  "--public-key", pem, "--cache", tmp_path / "cache", "--timeout", "2", home=home)
    assert proc.returncode == 3  # no usable document: no link and nothing cached
    assert "Traceback" not in proc.stderr
    # One line, saying both reasons: the server cannot be reached, and there is no cached document.
    [line] = [x for x in (proc.stdout + proc.stderr).splitlines() if x.strip()]
    assert "AUV-01: NO usable coefficient document" in line, line
    assert "cannot reach the server (http://127.0.0.1:9): connection failed" in line and "Connection refused" in line
    assert line.endswith("; no cached document"), line
    assert not (tmp_path / "cache").exists() or not list((tmp_path / "cache").iterdir())
