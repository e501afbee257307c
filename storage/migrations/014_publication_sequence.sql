-- Catalog schema version 14 (issue 25, anti-rollback and key custody).
--
-- Every publication event of a (vehicle, sensor) -- an automatic publication, a reviewed
-- publish, a roll-back -- takes the next number of the vehicle's one monotonic publication
-- sequence (max over its versions + 1): coefficient_versions.publication_seq and published_at
-- are those of the version's latest publication, and are signed into the served document
-- (docs/coefficient-document.md, "Anti-rollback"). audit_log.publication_seq keeps each event's.
-- A version published before this migration gets the number of its vehicle's publication events
-- so far (its audit rows), so a sequence never starts again at 1 on an upgraded store.
--
-- signing_keys: the document-signing keys in service, by key id (the first server or command
-- that signs records its key; `magcal keys rotate` adds one and retires the older after an
-- overlap). A home whose key is not the catalog's refuses to serve or sign.

ALTER TABLE coefficient_versions ADD COLUMN publication_seq BIGINT;
ALTER TABLE coefficient_versions ADD COLUMN published_at TIMESTAMP;
ALTER TABLE audit_log ADD COLUMN publication_seq BIGINT;

UPDATE coefficient_versions SET published_at = status_changed_at,
    publication_seq = (SELECT count(*) FROM audit_log a WHERE a.vehicle_id = coefficient_versions.vehicle_id
                       AND a.action IN ('publish', 'publish_reviewed', 'rollback'))
WHERE status = 'published';
UPDATE coefficient_versions SET publication_seq = 1 WHERE status = 'published' AND publication_seq = 0;

CREATE TABLE signing_keys (
    key_id VARCHAR PRIMARY KEY,
    public_key_pem VARCHAR NOT NULL,
    added_at TIMESTAMP NOT NULL,
    -- NULL while in service; a retired key signs nothing more
    retired_at TIMESTAMP,
    -- a key signs beside its successor until then (the rotation's overlap)
    overlap_until TIMESTAMP
);
