"""Issue 25, item 3: several API servers on one PostgreSQL catalog sign with one key. The key id
in use is in the catalog; a server on another home whose key differs refuses to start (one line),
and starts once it holds the catalog's key."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from storage.store import Store

REPO = Path(__file__).resolve().parents[2]
MAGCAL = REPO / ".venv" / "bin" / "magcal"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_homes_on_one_catalog_sign_with_one_key(tmp_path, catalog_backend, subprocess_env):
    from config.settings import get_settings
    from services.keyring import KeyCustodyError, load_signing_keys
    from services.signing import key_id, load_or_create_key

    settings = get_settings(fresh=True)
    a, b = Store.open(tmp_path / "a"), Store.open(tmp_path / "b")  # one catalog: MAGCAL_CATALOG_URL
    a.versions.add("AUV-01", {"model": "axis-aligned", "bias": [1.0, 2.0, 3.0], "scale": [1.0, 1.0, 1.0]},
                   status="published")
    first = key_id(load_signing_keys(a, settings).primary)
    other = key_id(load_or_create_key(b.home / "keys" / "signing.pem"))  # home b made its own key
    with pytest.raises(KeyCustodyError) as info:
        load_signing_keys(b, settings)
    assert info.value.code == "signing_key_mismatch" and first in str(info.value) and other in str(info.value)

    env = dict(subprocess_env, MAGCAL_HOME=str(b.home))
    command = [str(MAGCAL)] if MAGCAL.exists() else [sys.executable, "-m", "services.cli"]
    proc = subprocess.run(command + ["serve", "--port", str(_free_port())], capture_output=True, text=True,
                          env=env, cwd=REPO, timeout=120)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "signing_key_mismatch" in lines[0], proc.stderr
    assert first in lines[0] and "Traceback" not in proc.stderr

    shutil.copy(a.home / "keys" / "signing.pem", b.home / "keys" / "signing.pem")  # the catalog's key, copied
    assert key_id(load_signing_keys(b, settings).primary) == first
    assert [k["key_id"] for k in b.signing_keys.in_service()] == [first]
    assert os.environ.get("MAGCAL_CATALOG_URL")  # the postgres variant: one catalog, two homes
