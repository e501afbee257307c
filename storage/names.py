"""Names the store owns, declared once: version and run statuses, token roles.

``StrEnum`` members are plain strings too, so they bind as SQL parameters and serialise as
their values. Standard library only (the API's schemas and the CLI import it).
"""

from __future__ import annotations

from enum import StrEnum


class VersionStatus(StrEnum):
    """A coefficient version's status: served, refused by its gates, replaced, or (issue 17)
    passed its gates but not served until an engineer publishes or rejects it."""

    PUBLISHED = "published"
    REJECTED = "rejected"
    SUPERSEDED = "superseded"
    CANDIDATE = "candidate"


class RunStatus(StrEnum):
    """A calibration run's status."""

    RUNNING = "running"
    SUCCEEDED = "succeeded"
    REJECTED = "rejected"
    FAILED = "failed"


class TokenRole(StrEnum):
    """An API token's role."""

    ADMIN = "admin"
    ENGINEER = "engineer"
    VEHICLE = "vehicle"


VERSION_STATUSES = tuple(s.value for s in VersionStatus)
RUN_STATUSES = tuple(s.value for s in RunStatus)
FINAL_RUN_STATUSES = (RunStatus.SUCCEEDED.value, RunStatus.REJECTED.value, RunStatus.FAILED.value)
TOKEN_ROLES = tuple(r.value for r in TokenRole)
