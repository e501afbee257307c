-- One row per vehicle: its current published version, the last drift check, counts.
WITH current_version AS (
    SELECT vehicle_id, version, document, created_at, status_changed_at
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
    SELECT vehicle_id, count(*) AS n_versions, max(version) AS latest_version
    FROM coefficient_versions GROUP BY vehicle_id
)
SELECT
    v.vehicle_id,
    c.version            AS current_version,
    c.created_at         AS current_created_at,
    c.status_changed_at  AS current_since,
    c.document           AS current_document,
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
LEFT JOIN current_version c USING (vehicle_id)
LEFT JOIN version_counts vc USING (vehicle_id)
LEFT JOIN trial_counts tc USING (vehicle_id)
LEFT JOIN last_drift d USING (vehicle_id)
ORDER BY v.vehicle_id
