"""Issue 25 item 6: a URL's password is never echoed — userinfo, ``password=`` parameters, a raw ``@``.

The driver's own error texts are real: psycopg's against a closed loopback port (port 1), where
libpq reads ``user:s3cr@t@127.0.0.1`` as the host ``t@127.0.0.1`` and says so.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from storage.catalog_pg import PostgresCatalog
from storage.errors import StoreError
from storage.redact import redact_driver_text, redact_urls, redacted_url

PASSWORD = "s3cr@tPa55"


@pytest.mark.parametrize("url, expected", [
    ("postgresql://alice:hunter2@db.example:5432/magcal", "postgresql://alice:***@db.example:5432/magcal"),
    (f"postgresql://alice:{PASSWORD}@127.0.0.1:1/magcal", "postgresql://alice:***@127.0.0.1:1/magcal"),
    ("postgresql://alice:pa%40ss@127.0.0.1/magcal", "postgresql://alice:***@127.0.0.1/magcal"),
    ("postgresql://alice@127.0.0.1/magcal?password=hunter2&sslmode=disable",
     "postgresql://alice@127.0.0.1/magcal?password=***&sslmode=disable"),
    ("postgresql://127.0.0.1/magcal?user=alice&PASSWORD=hunter2", "postgresql://127.0.0.1/magcal?user=alice&PASSWORD=***"),
    ("host=127.0.0.1 user=alice password=hunter2 dbname=magcal", "host=127.0.0.1 user=alice password=*** dbname=magcal"),
    ("postgresql://alice@127.0.0.1/magcal", "postgresql://alice@127.0.0.1/magcal"),
    ("s3://bucket/trials?region=eu-west-1", "s3://bucket/trials?region=eu-west-1"),
])
def test_every_form_of_url_password_is_masked(url, expected):
    assert redacted_url(url) == expected
    assert redact_urls(f"cannot reach {url} now") == f"cannot reach {expected} now"


@pytest.mark.parametrize("url", [
    f"postgresql://alice:{PASSWORD}@127.0.0.1:1/magcal",
    "postgresql://alice@127.0.0.1:1/magcal?password=hunter2hunter2",
    "postgresql://alice:hunter2hunter2@127.0.0.1:1/magcal",
])
def test_the_catalog_connection_error_quotes_no_piece_of_the_password(url, monkeypatch):
    monkeypatch.setenv("MAGCAL_CATALOG_POOL_SIZE", "0")
    with pytest.raises(StoreError) as e:
        PostgresCatalog(None, url).exists()
    message = str(e.value)
    assert "cannot be reached" in message and "***" in message
    for secret in (PASSWORD, "s3cr", "t@127", "hunter2"):
        assert secret not in message, message


def test_the_driver_text_of_a_raw_at_sign_is_masked():
    text = "failed to resolve host 't@127.0.0.1': [Errno -2] Name or service not known"
    assert redact_driver_text(text, "postgresql://u:s3cr@t@127.0.0.1:1/db") == \
        "failed to resolve host '***@127.0.0.1': [Errno -2] Name or service not known"


def test_a_command_refused_over_a_catalog_url_prints_no_password(tmp_path):
    out = subprocess.run([sys.executable, "-m", "services.cli", "fleet", "--home", str(tmp_path / "home")],
                         env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(Path(__file__).resolve().parents[2]),
                              "MAGCAL_CATALOG_URL": f"postgresql://alice:{PASSWORD}@127.0.0.1:1/magcal",
                              "MAGCAL_CATALOG_POOL_SIZE": "0"},
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("magcal: error: "), out.stderr
    assert "s3cr" not in out.stderr and "t@127" not in out.stderr and "Pa55" not in out.stderr
