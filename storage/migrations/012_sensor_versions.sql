-- Catalog schema version 12 (issue 17 item 3): one coefficient set per magnetometer. A version
-- belongs to (vehicle, sensor): numbers stay one gap-free series per vehicle, and at most one
-- version per (vehicle, sensor) is published (enforced by storage.repositories.versions; DuckDB
-- has no partial unique index). The sensor of a stored version is its document's sensor_id,
-- 'default' (the vehicle's unnamed sensor) for documents that name none. The audit rows and the
-- champion/challenger comparisons carry the sensor of their version.

ALTER TABLE coefficient_versions ADD COLUMN sensor_id VARCHAR DEFAULT 'default';
UPDATE coefficient_versions
    SET sensor_id = coalesce(nullif(json_extract_string(document, '$.sensor_id'), ''), 'default');
ALTER TABLE coefficient_versions ALTER COLUMN sensor_id SET NOT NULL;

ALTER TABLE audit_log ADD COLUMN sensor_id VARCHAR DEFAULT 'default';
UPDATE audit_log SET sensor_id = v.sensor_id FROM coefficient_versions v
    WHERE v.vehicle_id = audit_log.vehicle_id AND v.version = audit_log.version;
ALTER TABLE audit_log ALTER COLUMN sensor_id SET NOT NULL;

ALTER TABLE version_comparisons ADD COLUMN sensor_id VARCHAR DEFAULT 'default';
UPDATE version_comparisons SET sensor_id = v.sensor_id FROM coefficient_versions v
    WHERE v.vehicle_id = version_comparisons.vehicle_id AND v.version = version_comparisons.version;
ALTER TABLE version_comparisons ALTER COLUMN sensor_id SET NOT NULL;
