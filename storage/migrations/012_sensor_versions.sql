-- Catalog schema version 12 (issue 17 item 3): one coefficient set per magnetometer. A version
-- belongs to (vehicle, sensor): numbers stay one gap-free series per vehicle, and at most one
-- version per (vehicle, sensor) is published (enforced by storage.repositories.versions; DuckDB
-- has no partial unique index). The sensor of a stored version is its document's sensor_id,
-- 'default' (the vehicle's unnamed sensor) for documents that name none. The audit rows and the
-- champion/challenger comparisons carry the sensor of their version.

-- DuckDB cannot add a NOT NULL constraint to a column updated in the same transaction, so
-- coefficient_versions is rebuilt (as 010 did) with the sensor filled in; audit_log and
-- version_comparisons gain a column whose default is the unnamed sensor.

CREATE TABLE coefficient_versions_012 (
    vehicle_id         VARCHAR NOT NULL,
    version            INTEGER NOT NULL CHECK (version >= 1),
    status             VARCHAR NOT NULL CHECK (status IN ('published', 'rejected', 'superseded', 'candidate')),
    document           JSON NOT NULL,      -- immutable: the coefficient document (docs/coefficient-document.md) as created
    run_id             VARCHAR,
    input_key          VARCHAR,
    reasons            JSON,
    created_at         TIMESTAMP NOT NULL,
    status_changed_at  TIMESTAMP NOT NULL,
    sensor_id          VARCHAR NOT NULL DEFAULT 'default',   -- the document's sensor_id ('default': unnamed)
    PRIMARY KEY (vehicle_id, version)
);
INSERT INTO coefficient_versions_012 SELECT vehicle_id, version, status, document, run_id, input_key, reasons,
    created_at, status_changed_at, coalesce(nullif(json_extract_string(document, '$.sensor_id'), ''), 'default')
    FROM coefficient_versions;
DROP TABLE coefficient_versions;
ALTER TABLE coefficient_versions_012 RENAME TO coefficient_versions;

ALTER TABLE audit_log ADD COLUMN sensor_id VARCHAR DEFAULT 'default';
UPDATE audit_log SET sensor_id = coalesce((SELECT v.sensor_id FROM coefficient_versions v
    WHERE v.vehicle_id = audit_log.vehicle_id AND v.version = audit_log.version), 'default');

ALTER TABLE version_comparisons ADD COLUMN sensor_id VARCHAR DEFAULT 'default';
UPDATE version_comparisons SET sensor_id = coalesce((SELECT v.sensor_id FROM coefficient_versions v
    WHERE v.vehicle_id = version_comparisons.vehicle_id AND v.version = version_comparisons.version), 'default');
