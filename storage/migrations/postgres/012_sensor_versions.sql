-- PostgreSQL catalog, schema version 12 (issue 17 item 3; DuckDB's 012_sensor_versions.sql): one
-- coefficient set per magnetometer. A version belongs to (vehicle, sensor): numbers stay one
-- series per vehicle; at most one published version per (vehicle, sensor), enforced by the
-- database as well (the one-published-per-vehicle index of 004 becomes one per sensor). The
-- sensor of a stored version is its document's sensor_id, 'default' when it names none.

ALTER TABLE coefficient_versions ADD COLUMN sensor_id VARCHAR NOT NULL DEFAULT 'default';
UPDATE coefficient_versions
    SET sensor_id = coalesce(nullif(document::json ->> 'sensor_id', ''), 'default')
    WHERE coalesce(nullif(document::json ->> 'sensor_id', ''), 'default') <> 'default';
DROP INDEX coefficient_versions_one_published;
CREATE UNIQUE INDEX coefficient_versions_one_published ON coefficient_versions (vehicle_id, sensor_id)
    WHERE status = 'published';

ALTER TABLE audit_log ADD COLUMN sensor_id VARCHAR NOT NULL DEFAULT 'default';
UPDATE audit_log SET sensor_id = v.sensor_id FROM coefficient_versions v
    WHERE v.vehicle_id = audit_log.vehicle_id AND v.version = audit_log.version AND v.sensor_id <> 'default';

ALTER TABLE version_comparisons ADD COLUMN sensor_id VARCHAR NOT NULL DEFAULT 'default';
UPDATE version_comparisons SET sensor_id = v.sensor_id FROM coefficient_versions v
    WHERE v.vehicle_id = version_comparisons.vehicle_id AND v.version = version_comparisons.version
    AND v.sensor_id <> 'default';
