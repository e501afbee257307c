-- PostgreSQL catalog, schema version 10 (issue 17; DuckDB's 010_candidates.sql): the status
-- `candidate` (passed its gates, validated worse than the version in service: kept until an
-- engineer publishes or rejects it) and the champion/challenger comparisons. PostgreSQL can
-- alter the CHECK constraint in place (DuckDB rebuilds the table); the columns, their order,
-- the primary key and the one-published-per-vehicle index stay as they are.

ALTER TABLE coefficient_versions DROP CONSTRAINT coefficient_versions_status_check;
ALTER TABLE coefficient_versions ADD CONSTRAINT coefficient_versions_status_check
    CHECK (status IN ('published', 'rejected', 'superseded', 'candidate'));

-- One row per automatic publication decision with a champion: the challenger (the new
-- version), the champion (the version in service then), both figures on every data set used,
-- the tolerance, and the outcome ('published' or 'candidate'). Written in the transaction that
-- inserts the challenger into coefficient_versions (whose trigger of 005 counts the change).
CREATE TABLE version_comparisons (
    vehicle_id          VARCHAR NOT NULL,
    version             INTEGER NOT NULL,
    champion_version    INTEGER NOT NULL,
    outcome             VARCHAR NOT NULL CHECK (outcome IN ('published', 'candidate')),
    tolerance_deg       DOUBLE PRECISION NOT NULL,
    data                TEXT NOT NULL,
    compared_at         TIMESTAMP NOT NULL,
    PRIMARY KEY (vehicle_id, version)
);
