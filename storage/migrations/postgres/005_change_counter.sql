-- PostgreSQL catalog, schema version 5: a counter of the changes API replicas serve from files
-- (coefficient versions: publish, roll-back; tokens: create, revoke), bumped by triggers in the
-- writer's own transaction, with a NOTIFY on channel magcal_catalog_changes carrying the new
-- value when it commits. A replica polls the counter (a one-row read) and listens for the
-- notification; when it moves, it rewrites its published documents and token snapshot
-- (storage.catalog_watch). No DuckDB counterpart: one DuckDB file serves one host.

CREATE TABLE catalog_changes (
    id          INTEGER PRIMARY KEY CHECK (id = 1),
    n           BIGINT NOT NULL,
    changed_at  TIMESTAMP NOT NULL
);
INSERT INTO catalog_changes VALUES (1, 0, now() AT TIME ZONE 'UTC');

CREATE FUNCTION magcal_count_change() RETURNS trigger LANGUAGE plpgsql AS $$
DECLARE
    counter BIGINT;
BEGIN
    UPDATE catalog_changes SET n = n + 1, changed_at = now() AT TIME ZONE 'UTC' WHERE id = 1
        RETURNING n INTO counter;
    PERFORM pg_notify('magcal_catalog_changes', counter::text);
    RETURN NULL;
END $$;

CREATE TRIGGER coefficient_versions_changed AFTER INSERT OR UPDATE OR DELETE ON coefficient_versions
    FOR EACH STATEMENT EXECUTE FUNCTION magcal_count_change();
CREATE TRIGGER tokens_changed AFTER INSERT OR UPDATE OR DELETE ON tokens
    FOR EACH STATEMENT EXECUTE FUNCTION magcal_count_change();
