"""Issue 15 item 5: units are one of counts/nT/uT/mG/G, converted to nT exactly on the way to the
numerics, and a calibration's trials in units that do not fit together are refused before any fit."""

from __future__ import annotations

import dataclasses

import duckdb
import numpy as np
import pytest

from storage_helpers import trial_columns, write_csv
from fleet.run_inputs import resolve_trials
from storage.errors import ConflictError, InvalidUnitsError, UnitsMismatchError
from storage.units import NT_PER_UNIT, Units, check_trial_units, parse_units


def in_units(cols: dict, units: str) -> dict:
    """trial_columns (a field of ~490 mG) with mag_* in ``units``: ingest checks a physical unit
    against the earth's field (issue 24); counts stay as they are."""
    unit = parse_units(units)
    if not unit.physical:
        return cols
    k = NT_PER_UNIT["mG"] / unit.nT_per_unit
    return {**cols, **{c: cols[c] * k for c in ("mag_x", "mag_y", "mag_z")}}


@pytest.mark.parametrize("text, parsed", [("counts", "counts"), ("nT", "nT"), ("uT", "uT"), ("µT", "uT"),
                                          ("\u03bcT", "uT"), ("mG", "mG"), ("G", "G"), (" mG ", "mG"),
                                          ("counts:LIS3MDL-0", "counts:LIS3MDL-0"), (None, "counts")])
def test_accepted_spellings(text, parsed):
    assert str(parse_units(text)) == parsed


@pytest.mark.parametrize("text, hint", [("furlongs", ""), ("nt", "did you mean 'nT'?"), ("MG", "did you mean 'mG'?"),
                                        ("sensor units", "did you mean 'counts'?"), ("", ""), ("counts:", "sensor name"),
                                        ("gauss", "")])
def test_anything_else_is_refused_in_one_line(text, hint):
    with pytest.raises(InvalidUnitsError) as info:
        parse_units(text)
    message = str(info.value)
    assert "\n" not in message and "counts, nT, uT, mG, G" in message and hint in message
    assert info.value.code == "invalid_units"


@pytest.mark.parametrize("units, factor", [("nT", 1.0), ("uT", 1e3), ("µT", 1e3), ("mG", 100.0), ("G", 1e5),
                                           ("counts", 1.0)])
def test_stored_as_logged_and_loaded_in_nT(store, tmp_path, units, factor):
    cols = in_units(trial_columns(40), units)
    rec = store.trials.ingest_file(write_csv(tmp_path / "t.csv", cols), vehicle_id="AUV-01", kind="calibration", units=units)
    assert rec.units == str(parse_units(units))
    stored = store.trials.table(rec.trial_id)
    np.testing.assert_array_equal(stored.column("mag_x").to_numpy(), cols["mag_x"])  # the logged numbers
    trial = store.trials.load(rec.trial_id)
    assert trial.units == ("counts" if units == "counts" else "nT")
    for axis, name in enumerate(("mag_x", "mag_y", "mag_z")):
        np.testing.assert_array_equal(trial.mag[:, axis], cols[name] * factor)  # the exact factor, once


def test_unknown_units_are_refused_before_reading(store, tmp_path):
    with pytest.raises(InvalidUnitsError, match="'sensor units' are not one of"):
        store.trials.ingest_file(tmp_path / "does-not-exist.csv", vehicle_id="AUV-01", kind="calibration",
                          units="sensor units")
    assert store.trials.list()[1] == 0


def test_the_same_file_in_other_units_is_a_conflict(store, tmp_path):
    path = write_csv(tmp_path / "t.csv", trial_columns(20))
    first = store.trials.ingest_file(path, vehicle_id="AUV-01", kind="calibration", units="mG")
    assert store.trials.ingest_file(path, vehicle_id="AUV-01", kind="calibration", units="mG").trial_id == first.trial_id
    with pytest.raises(ConflictError, match="in mG, not counts"):
        store.trials.ingest_file(path, vehicle_id="AUV-01", kind="calibration", units="counts")


def _set(store, tmp_path, units: dict):
    ids = {}
    for i, (kind, u) in enumerate(units.items()):
        path = write_csv(tmp_path / f"{kind}.csv", in_units(trial_columns(20, seed=i, t0=1_622_541_600.0 + 100 * i), u))
        ids[kind] = store.trials.ingest_file(path, vehicle_id="AUV-01", kind=kind, units=u).trial_id
    return ids


def test_counts_with_a_physical_unit_are_refused_naming_both(store, tmp_path):
    ids = _set(store, tmp_path, {"calibration": "counts", "out_and_back": "mG"})
    with pytest.raises(UnitsMismatchError) as info:
        resolve_trials(store, "AUV-01")  # the latest set: what the CLI, the API and the processing use
    e = info.value
    assert e.code == "units_mismatch" and e.units == ("counts", "mG")
    assert e.trial_ids == (ids["calibration"], ids["out_and_back"])
    assert "in counts" in str(e) and "in mG" in str(e) and "\n" not in str(e)
    with pytest.raises(UnitsMismatchError):
        resolve_trials(store, "AUV-01", ids["calibration"], ids["out_and_back"])  # named trials too
    assert store.runs.list()[1] == 0  # nothing started


def test_physical_units_mix_and_the_fit_is_in_nT(store, tmp_path):
    ids = _set(store, tmp_path, {"calibration": "mG", "out_and_back": "µT", "validation": "nT"})
    assert resolve_trials(store, "AUV-01") == ids
    assert check_trial_units({k: store.trials.get(v) for k, v in ids.items()}) == "nT"


def test_counts_of_two_sensors_are_refused(store, tmp_path):
    _set(store, tmp_path, {"calibration": "counts:HMC5883-0", "out_and_back": "counts:HMC5883-1"})
    with pytest.raises(UnitsMismatchError, match="counts:HMC5883-0 .* counts:HMC5883-1"):
        resolve_trials(store, "AUV-01")


def test_a_validation_trial_in_other_units_is_refused(store, tmp_path):
    _set(store, tmp_path, {"calibration": "counts", "out_and_back": "counts", "validation": "G"})
    with pytest.raises(UnitsMismatchError, match="validation trial .* in G"):
        resolve_trials(store, "AUV-01")


def test_a_store_from_before_units_were_checked(store, tmp_path):
    """'sensor units' (the old default) and other free text read as counts."""
    ids = _set(store, tmp_path, {"calibration": "counts", "out_and_back": "counts", "validation": "mG"})
    con = duckdb.connect(str(store.catalog_path))
    con.execute("UPDATE trials SET units = 'sensor units' WHERE trial_id = ?", [ids["calibration"]])
    con.execute("UPDATE trials SET units = 'LSB' WHERE trial_id = ?", [ids["out_and_back"]])
    con.close()
    assert store.trials.get(ids["calibration"]).units == "counts"
    assert store.trials.load(ids["out_and_back"]).units == "counts"
    with pytest.raises(UnitsMismatchError, match="in counts .* in mG"):
        resolve_trials(store, "AUV-01")
    assert resolve_trials(store, "AUV-01", validation=None, calibration=ids["calibration"],
                          out_and_back=ids["out_and_back"]) == {"calibration": ids["calibration"],
                                                                "out_and_back": ids["out_and_back"]}


def test_apply_to_a_log_in_other_physical_units(tmp_path):
    """``fleet.apply``: a document fitted in nT applied to a log in mG converts the readings first."""
    import pyarrow.parquet as pq

    from fleet.apply import apply_to_file

    doc = {"model": "axis-aligned", "bias": [-186500.0, 138500.0, -90300.0], "scale": [19.9, 9.2, 26.1],
           "swing_rad": {"A": 0.01}, "raw_units": "nT"}
    cols = trial_columns(30)
    in_nT = write_csv(tmp_path / "nT.csv", {**cols, **{k: cols[k] * 100 for k in ("mag_x", "mag_y", "mag_z")}})
    in_mG = write_csv(tmp_path / "mG.csv", cols)
    apply_to_file(doc, in_nT, tmp_path / "a.parquet")
    apply_to_file(doc, in_mG, tmp_path / "b.parquet", raw_units="mG")
    a, b = pq.read_table(tmp_path / "a.parquet"), pq.read_table(tmp_path / "b.parquet")
    np.testing.assert_allclose(b.column("heading_deg").to_numpy(), a.column("heading_deg").to_numpy(), atol=1e-9)
    np.testing.assert_allclose(b.column("field_total_nT").to_numpy(), a.column("field_total_nT").to_numpy(),
                               rtol=1e-12)
    with pytest.raises(ValueError, match="readings in counts cannot be applied to a document fitted on nT"):
        apply_to_file(doc, in_mG, tmp_path / "c.parquet", raw_units="counts")


def test_units_text_is_read_without_its_surrounding_spaces():
    # A new string object, equal to "counts" but not the same one: compared by value.
    assert parse_units(" counts ") == parse_units("counts") and parse_units(" counts ").sensor is None
    assert parse_units(" counts:mag1 ").sensor == "mag1"


def test_a_refused_units_text_gets_the_hint_for_its_mistake():
    with pytest.raises(InvalidUnitsError) as info:
        parse_units("counts:no spaces allowed")
    assert str(info.value).endswith("(a sensor name after 'counts:' is 1-32 letters, digits, '.', '_' or '-')")
    with pytest.raises(InvalidUnitsError) as info:
        parse_units("NT")
    assert str(info.value).endswith("(did you mean 'nT'?)") and "sensor name" not in str(info.value)
    with pytest.raises(InvalidUnitsError) as info:
        parse_units("furlongs:x")
    assert "sensor name" not in str(info.value) and "did you mean" not in str(info.value)


def test_units_compare_by_value_not_identity():
    counts = "".join(["coun", "ts"])  # equal to storage.units.COUNTS, another object
    assert not Units(counts).physical and Units("".join(["m", "G"])).physical
    trials = {"calibration": _Record("trl_1", "counts:mag1"), "out_and_back": _Record("trl_2", "counts:" + "mag1")}
    assert check_trial_units(trials) == "counts:mag1"


def test_sensor_units_text_suggests_counts():
    with pytest.raises(InvalidUnitsError) as info:
        parse_units("Sensor Units")
    assert str(info.value).endswith("(did you mean 'counts'?)")


@dataclasses.dataclass(frozen=True)
class _Record:
    trial_id: str
    units: str


def test_mismatched_units_are_refused_in_either_order():
    for first, second in (("nT", "counts"), ("counts", "nT"), ("counts:b", "counts:a"), ("counts:a", "counts:b")):
        with pytest.raises(UnitsMismatchError):
            check_trial_units({"calibration": _Record("trl_1", first), "out_and_back": _Record("trl_2", second)})


def test_only_counts_names_a_sensor_and_only_sensor_units_suggests_counts():
    for text in ("a:mag1", "G:mag1"):  # a name that sorts before "counts" is not counts
        with pytest.raises(InvalidUnitsError) as info:
            parse_units(text)
        assert "sensor name" not in str(info.value), text
    with pytest.raises(InvalidUnitsError) as info:
        parse_units("zzz")  # sorts after "sensor units": no suggestion
    assert "did you mean" not in str(info.value)


def test_a_units_value_is_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        parse_units("nT").name = "mG"
