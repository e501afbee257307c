"""Bearer-token authentication and the three roles.

Roles: ``vehicle`` (reads its own vehicle's coefficients and nothing else — or, for a token
limited to one magnetometer, that sensor's coefficients asked with ``?sensor=ID``), ``engineer``
(every engineering endpoint), ``admin`` (everything an engineer may, plus creating, listing
and revoking tokens).

A presented secret is hashed (SHA-256, as the store keeps it), looked up in the in-memory copy
of the store's token snapshot (``auth/tokens.json``, reloaded when the file changes, so a
revocation takes effect at the next request), and the stored hash is then compared with
:func:`hmac.compare_digest`. Secrets are never logged and never kept beyond the request.

May import: storage (hash_secret), services.cache, services.errors, the standard library.
"""

from __future__ import annotations

import hashlib
import hmac
from dataclasses import dataclass

from services.cache import TokenSnapshotCache
from storage.names import TOKEN_ROLES, TokenRole
from services.errors import Problem, ProblemCode, forbidden, unauthorized

ROLES = TOKEN_ROLES
ENGINEER_ROLES = frozenset({TokenRole.ENGINEER, TokenRole.ADMIN})


@dataclass(frozen=True)
class Principal:
    """Who is calling: the token's id, role and (for a vehicle token) its vehicle, and the one
    magnetometer it is limited to (``sensor_id``; None: the whole vehicle)."""

    token_id: str
    role: str
    vehicle_id: str | None = None
    sensor_id: str | None = None

    @property
    def is_engineer(self) -> bool:
        return self.role in ENGINEER_ROLES

    def can_read_vehicle(self, vehicle_id: str) -> bool:
        return self.is_engineer or (self.role == "vehicle" and self.vehicle_id == vehicle_id)


def bearer_secret(authorization: str | None) -> str | None:
    """The secret of an ``Authorization: Bearer <secret>`` header value (None for another scheme or none)."""
    if not authorization:
        return None
    scheme, _, value = authorization.partition(" ")
    return value.strip() if scheme.lower() == "bearer" else None


def authenticate(secret: str | None, snapshot: TokenSnapshotCache) -> Principal:
    """The principal a bearer secret stands for; a 401 :class:`Problem` if none or unknown."""
    if not secret:
        raise unauthorized("this endpoint needs a bearer token: send 'Authorization: Bearer <token>'")
    digest = hashlib.sha256(secret.encode("utf-8", "surrogateescape")).hexdigest()
    tokens = snapshot.tokens()
    entry = tokens.get(digest)
    # The dict lookup is on a hash of the secret; compare the stored hash in constant time anyway.
    if entry is None or not hmac.compare_digest(entry["sha256"], digest):
        raise unauthorized("the bearer token is not valid (unknown or revoked)", invalid=True)
    return Principal(token_id=entry["token_id"], role=entry["role"], vehicle_id=entry.get("vehicle_id"),
                     sensor_id=entry.get("sensor_id"))


def require_engineer(principal: Principal) -> Principal:
    if not principal.is_engineer:
        raise forbidden(f"a {principal.role} token may not use this endpoint; it needs an engineer token",
                        ProblemCode.ROLE_FORBIDDEN, principal.role)
    return principal


def require_admin(principal: Principal) -> Principal:
    if principal.role != "admin":
        raise forbidden(f"a {principal.role} token may not manage tokens; it needs an admin token",
                        ProblemCode.ROLE_FORBIDDEN, principal.role)
    return principal


def require_vehicle_reader(principal: Principal, vehicle_id: str, sensor: str | None = None) -> Principal:
    """The principal if it may read ``vehicle_id``'s coefficients as asked (``sensor``: the
    request's ``?sensor=``); a 403 :class:`Problem` with a one-line reason otherwise."""
    if not principal.can_read_vehicle(vehicle_id):
        raise forbidden("this token may read only its own vehicle's coefficients", ProblemCode.VEHICLE_FORBIDDEN,
                        vehicle_id)
    if principal.sensor_id is not None and not principal.is_engineer:
        if sensor is None:
            raise forbidden(f"this token is limited to magnetometer {principal.sensor_id}: ask with "
                            f"?sensor={principal.sensor_id}", ProblemCode.SENSOR_QUERY_REQUIRED)
        if sensor != principal.sensor_id:
            raise forbidden(f"this token may read only magnetometer {principal.sensor_id}'s coefficients, "
                            "not another sensor's", ProblemCode.SENSOR_FORBIDDEN, sensor)
    return principal


__all__ = ["ROLES", "Principal", "Problem", "authenticate", "bearer_secret", "require_engineer", "require_admin",
           "require_vehicle_reader"]
