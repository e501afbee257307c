-- The named views of the analytics copy (issue 29; documented in docs/queries.md). They read the
-- catalog's tables copied into schema raw (tokens never copied), raw.unit_factors (each trial
-- units spelling and its exact factor to nT, from storage.units) and raw.samples (every
-- catalogued trial's rows, as logged). Times are UTC; angles [deg]; magnetic field as logged
-- (mag_*) and in nT (mag_*_nT, null for counts: a sensor's own units have no known scale).

CREATE VIEW trials AS
SELECT t.trial_id, t.vehicle_id, t.kind, t.start_time, t.end_time, t.n_rows,
       t.site_lat_deg, t.site_lon_deg, t.units, u.nT_per_unit,
       t.source_name, t.ingested_at, t.data_path, t.columns_present, t.content_sha256, t.metadata
FROM raw.trials t LEFT JOIN raw.unit_factors u ON u.units = t.units;

CREATE VIEW versions AS
SELECT v.vehicle_id, v.sensor_id, v.version, v.status, v.created_at, v.status_changed_at, v.run_id,
       v.input_key, v.reasons, json_extract(v.document, '$.quality') AS quality,
       json_extract_string(v.document, '$.model') AS model,
       coalesce(g.n_gates, 0) AS n_gates, coalesce(g.n_gates_failed, 0) AS n_gates_failed, g.gates,
       v.document
FROM raw.coefficient_versions v
LEFT JOIN (SELECT run_id, count(*) AS n_gates, count(*) FILTER (WHERE passed = false) AS n_gates_failed,
                  list({'name': name, 'passed': passed, 'data': data} ORDER BY seq) AS gates
           FROM raw.gate_results GROUP BY run_id) g ON g.run_id = v.run_id;

CREATE VIEW published AS
SELECT vehicle_id, sensor_id, version, created_at, status_changed_at AS published_at, run_id, quality,
       n_gates_failed, document
FROM versions WHERE status = 'published';

CREATE VIEW run_steps AS
SELECT s.run_id, r.vehicle_id, s.seq, s.step, s.duration_s, s.recorded_at, s.inputs, s.outputs
FROM raw.run_steps s LEFT JOIN raw.calibration_runs r ON r.run_id = s.run_id;

CREATE VIEW runs AS
SELECT r.run_id, r.vehicle_id, r.status, r.version, r.created_at, r.finished_at,
       date_diff('microsecond', r.created_at, r.finished_at) / 1e6 AS duration_s, r.error,
       r.inputs, r.parameters, r.metrics, coalesce(s.n_steps, 0) AS n_steps, s.steps
FROM raw.calibration_runs r
LEFT JOIN (SELECT run_id, count(*) AS n_steps,
                  list({'seq': seq, 'step': step, 'duration_s': duration_s, 'recorded_at': recorded_at}
                       ORDER BY seq) AS steps
           FROM raw.run_steps GROUP BY run_id) s ON s.run_id = r.run_id;

CREATE VIEW drift_checks AS
SELECT d.id, d.vehicle_id, d.trial_id, d.version, d.flagged, d.reasons, d.metrics, d.checked_at
FROM raw.drift_checks d;

CREATE VIEW samples AS
SELECT s.*, t.units, s.mag_x * u.nT_per_unit AS mag_x_nT, s.mag_y * u.nT_per_unit AS mag_y_nT,
       s.mag_z * u.nT_per_unit AS mag_z_nT
FROM raw.samples s JOIN raw.trials t ON t.trial_id = s.trial_id
LEFT JOIN raw.unit_factors u ON u.units = t.units;
