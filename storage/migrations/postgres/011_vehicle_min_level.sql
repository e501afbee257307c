-- PostgreSQL catalog, schema version 11 (issue 17; DuckDB's 011_vehicle_min_level.sql): per
-- vehicle, the lowest calibration level the automatic processing produces (spin < backstep <
-- swing); a vehicle without a row gets 'swing', the whole method. Who set it, when and why are
-- kept with it. Read by the processing and the API from the catalog (no served file): the change
-- counter of 005 need not count it.

CREATE TABLE vehicle_levels (
    vehicle_id  VARCHAR PRIMARY KEY,
    min_level   VARCHAR NOT NULL CHECK (min_level IN ('spin', 'backstep', 'swing')),
    set_by      VARCHAR NOT NULL,
    reason      VARCHAR NOT NULL,
    set_at      TIMESTAMP NOT NULL
);
