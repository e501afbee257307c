-- PostgreSQL catalog, schema version 13 (issue 17; DuckDB's 013_token_sensor.sql): a vehicle
-- token may be limited to one magnetometer of its vehicle; NULL keeps the whole vehicle. The
-- tokens trigger of 005 already counts the change, so replicas rewrite their token snapshot.

ALTER TABLE tokens ADD COLUMN sensor_id VARCHAR;
ALTER TABLE tokens ADD CONSTRAINT tokens_sensor_only_vehicle CHECK (sensor_id IS NULL OR role = 'vehicle');
