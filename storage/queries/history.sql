-- A vehicle's calibration history as one time-ordered list of events (sensor_id: the magnetometer of
-- a version's events; NULL for trials, runs and drift checks).
SELECT * FROM (
    SELECT ingested_at AS "at", 'trial_ingested' AS event, NULL::INTEGER AS version, NULL AS run_id,
           trial_id, NULL AS actor, kind AS status, source_name AS detail, NULL::VARCHAR AS sensor_id
    FROM trials WHERE vehicle_id = $vehicle_id
    UNION ALL
    SELECT created_at, 'run', version, run_id, NULL, NULL, status, error, NULL
    FROM calibration_runs WHERE vehicle_id = $vehicle_id
    UNION ALL
    -- The status the version was created with: its immutable document's (the row's is the current one).
    SELECT created_at, 'version_created', version, run_id, NULL, NULL,
           coalesce(CAST(document AS JSON) ->> 'status', status), CAST(reasons AS VARCHAR), sensor_id
    FROM coefficient_versions WHERE vehicle_id = $vehicle_id
    UNION ALL
    SELECT acted_at, action, version, NULL, NULL, actor,
           CASE WHEN previous_version IS NULL THEN NULL ELSE 'from version ' || previous_version END, reason, sensor_id
    FROM audit_log WHERE vehicle_id = $vehicle_id
    UNION ALL
    SELECT checked_at, 'drift_check', version, NULL, trial_id, NULL,
           CASE WHEN flagged THEN 'flagged' ELSE 'ok' END, CAST(reasons AS VARCHAR), NULL
    FROM drift_checks WHERE vehicle_id = $vehicle_id
    UNION ALL
    -- The comparison data as JSON text on both backends: Store.history reads the summary from it.
    SELECT compared_at, 'comparison', version, NULL, NULL, NULL, outcome, CAST(data AS VARCHAR), sensor_id
    FROM version_comparisons WHERE vehicle_id = $vehicle_id
) AS events
WHERE ($since IS NULL OR "at" >= $since) AND ($until IS NULL OR "at" <= $until)
ORDER BY "at", event
