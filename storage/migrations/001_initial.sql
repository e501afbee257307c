-- Catalog schema version 1: vehicles, trials, calibration runs, coefficient versions, audit, drift.
-- Times are TIMESTAMP holding UTC. JSON columns hold what the pipeline recorded, as it recorded it.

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
    site_lat_deg    DOUBLE,
    site_lon_deg    DOUBLE,
    units           VARCHAR NOT NULL,
    content_sha256  VARCHAR NOT NULL UNIQUE,
    source_name     VARCHAR NOT NULL,
    ingested_at     TIMESTAMP NOT NULL,
    data_path       VARCHAR NOT NULL,      -- relative to the store's home
    columns_present VARCHAR[] NOT NULL,    -- contract columns the source file had
    metadata        JSON
);

CREATE TABLE calibration_runs (
    run_id       VARCHAR PRIMARY KEY,
    vehicle_id   VARCHAR NOT NULL,
    status       VARCHAR NOT NULL CHECK (status IN ('running', 'succeeded', 'rejected', 'failed')),
    inputs       JSON,
    parameters   JSON,
    metrics      JSON,
    error        VARCHAR,
    version      INTEGER,
    created_at   TIMESTAMP NOT NULL,
    finished_at  TIMESTAMP
);

CREATE TABLE run_steps (
    run_id       VARCHAR NOT NULL,
    seq          INTEGER NOT NULL,
    step         VARCHAR NOT NULL,
    inputs       JSON,
    outputs      JSON,
    duration_s   DOUBLE,
    recorded_at  TIMESTAMP NOT NULL,
    PRIMARY KEY (run_id, seq)
);

CREATE TABLE backstep_passes (
    run_id      VARCHAR NOT NULL,
    pass_index  INTEGER NOT NULL,
    data        JSON NOT NULL,
    PRIMARY KEY (run_id, pass_index)
);

CREATE TABLE gate_results (
    run_id   VARCHAR NOT NULL,
    seq      INTEGER NOT NULL,
    name     VARCHAR NOT NULL,
    passed   BOOLEAN,
    data     JSON,
    PRIMARY KEY (run_id, seq)
);

CREATE TABLE coefficient_versions (
    vehicle_id         VARCHAR NOT NULL,
    version            INTEGER NOT NULL CHECK (version >= 1),
    status             VARCHAR NOT NULL CHECK (status IN ('published', 'rejected', 'superseded')),
    document           JSON NOT NULL,      -- immutable: the coefficient document (docs/coefficient-document.md) as created
    run_id             VARCHAR,
    input_key          VARCHAR,
    reasons            JSON,
    created_at         TIMESTAMP NOT NULL,
    status_changed_at  TIMESTAMP NOT NULL,
    PRIMARY KEY (vehicle_id, version)
);

CREATE SEQUENCE audit_id_seq START 1;
CREATE TABLE audit_log (
    id                BIGINT PRIMARY KEY DEFAULT nextval('audit_id_seq'),
    acted_at          TIMESTAMP NOT NULL,
    actor             VARCHAR NOT NULL,
    action            VARCHAR NOT NULL,    -- publish (new version), publish_reviewed, rollback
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
    metrics     JSON,
    flagged     BOOLEAN NOT NULL,
    reasons     JSON,
    checked_at  TIMESTAMP NOT NULL
);
