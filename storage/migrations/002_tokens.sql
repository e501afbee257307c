-- Catalog schema version 2: API tokens. Only the SHA-256 of a secret is stored.

CREATE TABLE tokens (
    token_id       VARCHAR PRIMARY KEY,
    role           VARCHAR NOT NULL CHECK (role IN ('admin', 'engineer', 'vehicle')),
    vehicle_id     VARCHAR,
    secret_sha256  VARCHAR NOT NULL UNIQUE,
    created_at     TIMESTAMP NOT NULL,
    revoked_at     TIMESTAMP,
    label          VARCHAR,
    CHECK ((role = 'vehicle') = (vehicle_id IS NOT NULL))
);
