-- One row per vehicle and sensor (issue 17: one coefficient set per magnetometer): the sensor's
-- current published version and its version counts; the vehicle's last drift check and trial
-- counts. A vehicle without versions has one row, sensor 'default'.
WITH sensors AS (
    SELECT DISTINCT vehicle_id, sensor_id FROM coefficient_versions
),
current_version AS (
    SELECT vehicle_id, sensor_id, version, document, created_at, status_changed_at, publication_seq
    FROM coefficient_versions
    WHERE status = 'published'
),
last_drift AS (
    SELECT vehicle_id, checked_at, flagged, reasons, version, metrics
    FROM (
        SELECT *, row_number() OVER (PARTITION BY vehicle_id ORDER BY checked_at DESC, id DESC) AS rn
        FROM drift_checks
    ) AS ranked
    WHERE rn = 1
),
trial_counts AS (
    SELECT vehicle_id, count(*) AS n_trials, max(end_time) AS last_trial_end
    FROM trials GROUP BY vehicle_id
),
version_counts AS (
    SELECT vehicle_id, sensor_id, count(*) AS n_versions, max(version) AS latest_version
    FROM coefficient_versions GROUP BY vehicle_id, sensor_id
)
SELECT
    v.vehicle_id,
    coalesce(s.sensor_id, 'default') AS sensor_id,
    c.version            AS current_version,
    c.created_at         AS current_created_at,
    c.status_changed_at  AS current_since,
    c.document           AS current_document,
    c.publication_seq    AS current_publication_seq,
    vc.latest_version,
    coalesce(vc.n_versions, 0) AS n_versions,
    coalesce(tc.n_trials, 0)   AS n_trials,
    tc.last_trial_end,
    d.checked_at         AS last_drift_at,
    d.flagged            AS last_drift_flagged,
    d.reasons            AS last_drift_reasons,
    d.version            AS last_drift_version,
    d.metrics            AS last_drift_metrics
FROM vehicles v
LEFT JOIN sensors s ON s.vehicle_id = v.vehicle_id
LEFT JOIN current_version c ON c.vehicle_id = v.vehicle_id AND c.sensor_id = s.sensor_id
LEFT JOIN version_counts vc ON vc.vehicle_id = v.vehicle_id AND vc.sensor_id = s.sensor_id
LEFT JOIN trial_counts tc ON tc.vehicle_id = v.vehicle_id
LEFT JOIN last_drift d ON d.vehicle_id = v.vehicle_id
ORDER BY v.vehicle_id, sensor_id
