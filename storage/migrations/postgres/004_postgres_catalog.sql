-- PostgreSQL catalog, schema version 4: the tables of DuckDB's migrations 001-003 (same names,
-- columns and constraints), with JSON columns as TEXT holding the same JSON text, and the two
-- DuckDB functions the store's SQL uses. Later changes: a file with the same number as
-- DuckDB's (storage/migrations/NNN_*.sql) doing the same in PostgreSQL's dialect.

CREATE TABLE vehicles (
    vehicle_id  VARCHAR PRIMARY KEY,
    created_at  TIMESTAMP NOT NULL
);

CREATE TABLE trials (
    trial_id        VARCHAR PRIMARY KEY,
    vehicle_id      VARCHAR NOT NULL,
    kind            VARCHAR NOT NULL CHECK (kind IN ('calibration', 'out_and_back', 'validation', 'mission')),
    start_time      TIMESTAMP NOT NULL,
    end_time        TIMESTAMP NOT NULL,
    n_rows          BIGINT NOT NULL,
    site_lat_deg    DOUBLE PRECISION,
    site_lon_deg    DOUBLE PRECISION,
    units           VARCHAR NOT NULL,
    content_sha256  VARCHAR NOT NULL UNIQUE,
    source_name     VARCHAR NOT NULL,
    ingested_at     TIMESTAMP NOT NULL,
    data_path       VARCHAR NOT NULL,
    columns_present VARCHAR[] NOT NULL,
    metadata        TEXT,
    file_sha256     VARCHAR
);

CREATE TABLE calibration_runs (
    run_id            VARCHAR PRIMARY KEY,
    vehicle_id        VARCHAR NOT NULL,
    status            VARCHAR NOT NULL CHECK (status IN ('running', 'succeeded', 'rejected', 'failed')),
    inputs            TEXT,
    parameters        TEXT,
    metrics           TEXT,
    error             VARCHAR,
    version           INTEGER,
    created_at        TIMESTAMP NOT NULL,
    finished_at       TIMESTAMP,
    owner_host        VARCHAR,
    owner_pid         INTEGER,
    lease_expires_at  TIMESTAMP
);

CREATE TABLE run_steps (
    run_id       VARCHAR NOT NULL,
    seq          INTEGER NOT NULL,
    step         VARCHAR NOT NULL,
    inputs       TEXT,
    outputs      TEXT,
    duration_s   DOUBLE PRECISION,
    recorded_at  TIMESTAMP NOT NULL,
    PRIMARY KEY (run_id, seq)
);

CREATE TABLE backstep_passes (
    run_id      VARCHAR NOT NULL,
    pass_index  INTEGER NOT NULL,
    data        TEXT NOT NULL,
    PRIMARY KEY (run_id, pass_index)
);

CREATE TABLE gate_results (
    run_id   VARCHAR NOT NULL,
    seq      INTEGER NOT NULL,
    name     VARCHAR NOT NULL,
    passed   BOOLEAN,
    data     TEXT,
    PRIMARY KEY (run_id, seq)
);

-- The primary key is what keeps versions unique across hosts: a writer numbering max + 1 inside
-- its transaction cannot commit a number another writer committed.
CREATE TABLE coefficient_versions (
    vehicle_id         VARCHAR NOT NULL,
    version            INTEGER NOT NULL CHECK (version >= 1),
    status             VARCHAR NOT NULL CHECK (status IN ('published', 'rejected', 'superseded')),
    document           TEXT NOT NULL,
    run_id             VARCHAR,
    input_key          VARCHAR,
    reasons            TEXT,
    created_at         TIMESTAMP NOT NULL,
    status_changed_at  TIMESTAMP NOT NULL,
    PRIMARY KEY (vehicle_id, version)
);
-- At most one published version per vehicle, enforced by the database as well.
CREATE UNIQUE INDEX coefficient_versions_one_published ON coefficient_versions (vehicle_id)
    WHERE status = 'published';

CREATE SEQUENCE audit_id_seq START 1;
CREATE TABLE audit_log (
    id                BIGINT PRIMARY KEY DEFAULT nextval('audit_id_seq'),
    acted_at          TIMESTAMP NOT NULL,
    actor             VARCHAR NOT NULL,
    action            VARCHAR NOT NULL,
    vehicle_id        VARCHAR NOT NULL,
    version           INTEGER NOT NULL,
    previous_version  INTEGER,
    reason            VARCHAR
);

CREATE SEQUENCE drift_id_seq START 1;
CREATE TABLE drift_checks (
    id          BIGINT PRIMARY KEY DEFAULT nextval('drift_id_seq'),
    vehicle_id  VARCHAR NOT NULL,
    trial_id    VARCHAR NOT NULL,
    version     INTEGER,
    metrics     TEXT,
    flagged     BOOLEAN NOT NULL,
    reasons     TEXT,
    checked_at  TIMESTAMP NOT NULL
);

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

-- DuckDB's list_contains(list, element) and json_exists(json, path), as the store's SQL uses them.
CREATE FUNCTION list_contains(items anycompatiblearray, item anycompatible) RETURNS boolean
    LANGUAGE sql IMMUTABLE AS $$ SELECT item = ANY(items) $$;
CREATE FUNCTION json_exists(doc text, path text) RETURNS boolean
    LANGUAGE sql IMMUTABLE AS $$ SELECT jsonb_path_exists(doc::jsonb, path::jsonpath) $$;
