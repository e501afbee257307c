-- Catalog schema version 11 (issue 17): per vehicle, the lowest calibration level the automatic
-- processing produces (spin < backstep < swing); a vehicle without a row gets 'swing', the whole
-- method. Who set it, when and why are kept with it.

CREATE TABLE vehicle_levels (
    vehicle_id  VARCHAR PRIMARY KEY,
    min_level   VARCHAR NOT NULL CHECK (min_level IN ('spin', 'backstep', 'swing')),
    set_by      VARCHAR NOT NULL,
    reason      VARCHAR NOT NULL,
    set_at      TIMESTAMP NOT NULL
);
