-- Catalog schema version 10 (issue 17): a version that passed its gates but validates worse than
-- the one in service is kept as a `candidate` until an engineer publishes or rejects it; the
-- champion/challenger comparison made before every automatic publication is recorded.
-- DuckDB cannot alter a CHECK constraint, so coefficient_versions is rebuilt with the new one.

CREATE TABLE coefficient_versions_010 (
    vehicle_id         VARCHAR NOT NULL,
    version            INTEGER NOT NULL CHECK (version >= 1),
    status             VARCHAR NOT NULL CHECK (status IN ('published', 'rejected', 'superseded', 'candidate')),
    document           JSON NOT NULL,      -- immutable: the coefficient document (docs/coefficient-document.md) as created
    run_id             VARCHAR,
    input_key          VARCHAR,
    reasons            JSON,
    created_at         TIMESTAMP NOT NULL,
    status_changed_at  TIMESTAMP NOT NULL,
    PRIMARY KEY (vehicle_id, version)
);
INSERT INTO coefficient_versions_010 SELECT vehicle_id, version, status, document, run_id, input_key, reasons,
    created_at, status_changed_at FROM coefficient_versions;
DROP TABLE coefficient_versions;
ALTER TABLE coefficient_versions_010 RENAME TO coefficient_versions;

-- One row per automatic publication decision with a champion: the challenger (the new
-- version), the champion (the version in service then), both figures on every data set used,
-- the tolerance, and the outcome ('published' or 'candidate').
CREATE TABLE version_comparisons (
    vehicle_id          VARCHAR NOT NULL,
    version             INTEGER NOT NULL,      -- the challenger
    champion_version    INTEGER NOT NULL,
    outcome             VARCHAR NOT NULL CHECK (outcome IN ('published', 'candidate')),
    tolerance_deg       DOUBLE NOT NULL,
    data                JSON NOT NULL,         -- {datasets: [{trial_id, kind, champion, challenger}], ...}
    compared_at         TIMESTAMP NOT NULL,
    PRIMARY KEY (vehicle_id, version)
);
