"""A store made by an older schema upgrades in place when opened."""

from __future__ import annotations

import datetime as dt

from storage.store import Store
from storage.catalog import Catalog, migrate, migrations, schema_version


def test_old_store_upgrades_in_place(tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    catalog = Catalog(home)
    with catalog.exclusive() as con:
        assert migrate(con, upto=1) == [1]
        now = dt.datetime(2026, 1, 1)
        con.execute("INSERT INTO vehicles VALUES ('AUV-01', ?)", [now])
        con.execute("INSERT INTO coefficient_versions VALUES ('AUV-01', 1, 'published', "
                    "'{\"bias\": [0, 0, 0], \"scale\": [1, 1, 1], \"version\": 1}', NULL, NULL, '[]', ?, ?)", [now, now])
        assert con.execute("SELECT count(*) FROM information_schema.tables WHERE table_name = 'tokens'").fetchone()[0] == 0
    store = Store.open(home)
    with catalog.shared() as con:
        assert schema_version(con) == max(n for n, _, _ in migrations())
        assert [r[0] for r in con.execute("SELECT version FROM schema_version ORDER BY version").fetchall()] == [n for n, _, _ in migrations()]
    assert store.versions.latest_published("AUV-01")["version"] == 1
    assert store.versions.read_published("AUV-01")["version"] == 1  # materialised on open
    token_id, _ = store.tokens.create("admin")
    assert store.tokens.list()[0]["token_id"] == token_id
    Store.open(home)  # opening again applies nothing and changes nothing
    with catalog.shared() as con:
        assert con.execute("SELECT count(*) FROM schema_version").fetchone()[0] == len(migrations())


def test_migration_files_are_numbered_without_gaps():
    # 001-00N without gaps, then each parallel line of work its own block (issue 17's from 010).
    numbers = [n for n, _, _ in migrations()]
    base = [n for n in numbers if n < 10]
    assert base == list(range(1, len(base) + 1))
    assert numbers == sorted(set(numbers))


def test_migration_014_numbers_the_versions_published_before_it(tmp_path):
    """Issue 25: a store upgraded to 014 gives its published versions a publication sequence (its
    vehicle's publication events so far), so the next publication is higher, never 1 again."""
    home = tmp_path / "home"
    store = Store.open(home)
    store.versions.add("AUV-01", {"bias": [0, 0, 0], "scale": [1, 1, 1]}, status="published")
    store.versions.add("AUV-01", {"bias": [1, 0, 0], "scale": [1, 1, 1]}, status="published")
    store.versions.rollback("AUV-01", 1, actor="t", reason="r")
    catalog = Catalog(home)
    with catalog.exclusive() as con:  # back to what schema 13 held
        con.execute("UPDATE coefficient_versions SET publication_seq = NULL, published_at = NULL")
        con.execute("UPDATE audit_log SET publication_seq = NULL")
        sql = next(text for n, _, text in migrations() if n == 14)
        for statement in sql.split(";"):
            if statement.strip().upper().startswith("UPDATE"):
                con.execute(statement)
    served = Store.open(home).versions.latest_published("AUV-01")
    assert served["version"] == 1 and served["publication"]["sequence"] == 3  # three publication events
    after = store.versions.add("AUV-01", {"bias": [2, 0, 0], "scale": [1, 1, 1]}, status="published")
    assert after["publication"]["sequence"] == 4
