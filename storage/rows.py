"""Catalog rows to and from Python: UTC times, JSON columns, reasons and gate outcomes.

Shared by the store's repositories (storage.store) and the repair (storage.repair): every catalog
time is a naive datetime holding UTC; every JSON column is written by :func:`json_text` and read
by :func:`json_value`; reasons and gates are stored as their records (calibration.reasons).

May import: calibration (reasons), numpy, the standard library.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
from pathlib import Path

import numpy as np

from calibration.reasons import Reason, upgrade_gates, upgrade_reasons
from storage.errors import StoreError


def utc_now() -> _dt.datetime:
    """The current time, UTC, as the naive datetime the catalog stores."""
    return _dt.datetime.now(_dt.timezone.utc).replace(tzinfo=None)


def iso_utc(value) -> str | None:
    """A catalog time as ISO-8601 UTC text with a ``Z``."""
    if value is None:
        return None
    if value.tzinfo is not None:
        value = value.astimezone(_dt.timezone.utc).replace(tzinfo=None)
    return value.isoformat(timespec="milliseconds") + "Z"


def utc_bound(value, name: str) -> _dt.datetime | None:
    """A time bound from a caller: datetime (naive means UTC), date or ISO text; None stays None."""
    if value is None:
        return None
    if isinstance(value, str):
        try:
            value = _dt.datetime.fromisoformat(value.replace("Z", "+00:00"))
        except ValueError as e:
            raise StoreError(f"{name} must be an ISO-8601 time such as 2026-01-31T12:00:00Z, got {value!r}") from e
    elif isinstance(value, _dt.date) and not isinstance(value, _dt.datetime):
        value = _dt.datetime(value.year, value.month, value.day)
    if not isinstance(value, _dt.datetime):
        raise StoreError(f"{name} must be a datetime, date or ISO-8601 text, got {type(value).__name__}")
    if value.tzinfo is not None:
        value = value.astimezone(_dt.timezone.utc).replace(tzinfo=None)
    return value


def json_ready(value):
    """JSON-ready copy: numpy scalars and arrays, dataclasses, paths, times; NaN/inf become null."""
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_ready(value.tolist())
    if isinstance(value, np.generic):
        return json_ready(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return json_ready(dataclasses.asdict(value))
    if isinstance(value, (_dt.datetime, _dt.date)):
        return iso_utc(value) if isinstance(value, _dt.datetime) else value.isoformat()
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, (str, int, bool)):
        return value
    raise StoreError(f"value of type {type(value).__name__} cannot be stored as JSON; convert it first")


def json_text(value) -> str | None:
    return None if value is None else json.dumps(json_ready(value), sort_keys=True)


def json_value(text):
    return None if text is None else json.loads(text)


def reason_records(reasons) -> list[dict]:
    """Reasons to store: :class:`calibration.reasons.Reason` objects or their records (a
    ``code`` and a ``message``); plain text is refused (it has no code a verdict could read)."""
    out = []
    for r in reasons or []:
        if isinstance(r, Reason):
            out.append(r.to_dict())
            continue
        try:
            out.append(Reason.from_dict(r).to_dict())
        except ValueError:
            raise StoreError(f"a reason must be a calibration.reasons.Reason or a record with 'code' and 'message', "
                             f"got {r!r}") from None
    return out


def gate_records(gates) -> list[dict]:
    """Gate outcomes to store: GateResult objects or records with ``name``, ``passed``, ``code``
    and ``message`` (``value``, ``limit`` and ``causes`` optional); others are refused."""
    out = []
    for g in gates or []:
        g = g.to_dict() if hasattr(g, "to_dict") else g
        if not isinstance(g, dict) or not {"name", "passed", "code", "message"} <= set(g):
            raise StoreError(f"a gate outcome needs 'name', 'passed', 'code' and 'message', got {g!r}")
        reason = Reason.from_dict(g)
        out.append(dict(json_ready(g), **reason.to_dict(), name=str(g["name"]), passed=bool(g["passed"]),
                        causes=reason_records(g.get("causes"))))
    return out


def stored_reasons(text) -> list[dict]:
    """Stored reasons as records, those written before codes upgraded (code ``legacy``)."""
    return [r.to_dict() for r in upgrade_reasons(json_value(text))]


def has_failed_gate(gates: list[dict], code: str) -> bool:
    """Whether a run's gates (upgraded) hold a failed gate with this code, or one caused by it."""
    return any(not g["passed"] and (g["code"] == code or any(c["code"] == code for c in g["causes"]))
               for g in upgrade_gates(gates))


def history_detail(row: dict):
    """A history event's detail in words: a version's or drift check's reasons (stored as a
    JSON list) as their messages joined with '; '; a comparison's summary (its data is JSON,
    read here rather than in SQL so the query runs on DuckDB and PostgreSQL alike)."""
    if row.get("event") in ("version_created", "drift_check") and row.get("detail"):
        try:
            return "; ".join(r.message for r in upgrade_reasons(json.loads(row["detail"]))) or None
        except ValueError:
            return row["detail"]
    if row.get("event") == "comparison" and row.get("detail"):
        try:
            data = json.loads(row["detail"])
        except ValueError:
            return row["detail"]
        summary = data.get("summary") if isinstance(data, dict) else None
        return None if summary is None else str(summary)
    return row.get("detail")


def fetch_dicts(cursor) -> list[dict]:
    names = [d[0] for d in cursor.description]
    return [dict(zip(names, row)) for row in cursor.fetchall()]


def epoch_us(value: _dt.datetime) -> int:
    """A catalog time as integer microseconds since the epoch (exact, unlike the ISO text)."""
    return int((value - _dt.datetime(1970, 1, 1)) / _dt.timedelta(microseconds=1))


def from_epoch_us(micros: int) -> _dt.datetime:
    return _dt.datetime(1970, 1, 1) + _dt.timedelta(microseconds=int(micros))


def fetch_page(con, table: str, columns: str, equal: dict, time_column: str, since, until, order: str,
               limit: int, offset: int, among: tuple[str, list] | None = None) -> tuple[list[dict], int]:
    """One page of ``table`` and the total: columns equal to the non-None values of ``equal``,
    ``time_column`` within [since, until], ``among`` = (column, values) the column in those
    values; values bound, table and column names from the calling repository only."""
    where, params = ["1=1"], []
    if among is not None:
        where.append(f"list_contains(?, {among[0]})")
        params.append(list(among[1]))
    for column, value in equal.items():
        if value is not None:
            where.append(f"{column} = ?")
            params.append(value)
    if since is not None:
        where.append(f"{time_column} >= ?")
        params.append(utc_bound(since, "since"))
    if until is not None:
        where.append(f"{time_column} <= ?")
        params.append(utc_bound(until, "until"))
    clause = " AND ".join(where)
    total = con.execute(f"SELECT count(*) FROM {table} WHERE {clause}", params).fetchone()[0]
    rows = fetch_dicts(con.execute(f"SELECT {columns} FROM {table} WHERE {clause} ORDER BY {order} LIMIT ? OFFSET ?",
                                   params + [int(limit), int(offset)]))
    return rows, int(total)
