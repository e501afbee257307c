-- Catalog schema version 13 (issue 17, tokens' scope per sensor): a vehicle token may be limited
-- to one magnetometer of its vehicle. NULL (every token made before, and any token made without
-- --sensor) keeps the whole vehicle. Only a vehicle token names a sensor (checked by the store).

ALTER TABLE tokens ADD COLUMN sensor_id VARCHAR;
