"""Many trials in one catalog transaction (``store.trials.ingest_many``, issue 28 item 3): what
is stored, what a file given again gives, and what a refusal leaves — nothing, on both backends."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from storage_helpers import assert_nothing_stored, trial_columns, write_csv
from storage import ConflictError, IngestError, StoreError
from storage.repair import check_store
from storage.repositories.trials import TrialSource


def table(seed: int, n: int = 120, scale: float = 1.0) -> pa.Table:
    columns = trial_columns(n, seed=seed, t0=1_622_541_600.0 + 3600.0 * seed)
    for axis in ("mag_x", "mag_y", "mag_z"):
        columns[axis] = columns[axis] * scale
    columns["time"] = pa.array((columns["time"] * 1e6).astype(np.int64)).cast(pa.timestamp("us", tz="UTC"))
    return pa.table(columns)


def source(vehicle: str, seed: int, kind: str = "calibration", **kw) -> TrialSource:
    return TrialSource(vehicle, kind, table=table(seed, **{k: kw.pop(k) for k in ("scale",) if k in kw}),
                       source_name=f"{vehicle}-{seed}.parquet", **kw)


def trial_folders(store) -> list:
    return sorted((store.home / "trials").glob("vehicle=*/trial=*"))


def test_many_trials_in_one_call_are_stored_each_with_its_file(store, tmp_path):
    csv = write_csv(tmp_path / "spin.csv", trial_columns(150, seed=99))
    sources = [source(f"AUV-0{v}", 10 * v + k, kind=("calibration", "out_and_back")[k % 2])
               for v in range(1, 4) for k in range(4)]
    sources.append(TrialSource("AUV-01", "validation", path=csv))
    records = store.trials.ingest_many(sources)
    assert len(records) == 13 and all(r.created for r in records)
    assert [r.vehicle_id for r in records] == [s.vehicle_id for s in sources]  # in the order given
    assert store.trials.list(limit=100)[1] == 13
    assert [store.trials.list(vehicle_id=f"AUV-0{v}")[1] for v in range(1, 4)] == [5, 4, 4]
    assert len(trial_folders(store)) == 13
    assert [store.trials.load(r.trial_id).n_samples for r in records] == [120] * 12 + [150]
    assert records[-1].source_name == "spin.csv" and records[-1].kind == "validation"
    assert {v["vehicle_id"] for v in store.list_vehicles()} == {"AUV-01", "AUV-02", "AUV-03"}
    assert list((store.home / "tmp").iterdir()) == []
    assert check_store(store.home).ok


def test_one_trial_at_a_time_and_in_one_call_store_the_same_row(store):
    one = store.trials.ingest_table(table(1), vehicle_id="AUV-01", kind="calibration", source_name="a.parquet")
    many = store.trials.ingest_many([TrialSource("AUV-02", "calibration", table=table(2), source_name="a.parquet")])[0]
    same = ("kind", "n_rows", "units", "source_name", "columns_present")
    assert {k: getattr(one, k) for k in same} == {k: getattr(many, k) for k in same}
    assert (one.start_time, many.start_time) == ("2021-06-01T11:00:00.000Z", "2021-06-01T12:00:00.000Z")


def test_the_same_bytes_again_give_the_stored_trial(store):
    first = store.trials.ingest_many([source("AUV-01", 1), source("AUV-01", 2)])
    again = store.trials.ingest_many([source("AUV-01", 2), source("AUV-01", 3), source("AUV-01", 3)])
    assert [r.created for r in again] == [False, True, False]
    assert again[0].trial_id == first[1].trial_id and again[1].trial_id == again[2].trial_id
    assert store.trials.list()[1] == 3 and len(trial_folders(store)) == 3
    assert store.trials.ingest_many([source("AUV-01", 1)])[0].created is False


def test_a_refused_log_leaves_the_store_as_it_was(store):
    store.trials.ingest_many([source("AUV-01", 1), source("AUV-01", 2)])
    bad = table(5).drop_columns(["lon_deg"])
    with pytest.raises(IngestError) as info:
        store.trials.ingest_many([source("AUV-01", 3), source("AUV-02", 4),
                                  TrialSource("AUV-02", "mission", table=bad, source_name="broken.parquet"),
                                  source("AUV-02", 6)])
    assert "broken.parquet" in str(info.value) and info.value.column == "lon_deg"
    assert store.trials.list()[1] == 2 and len(trial_folders(store)) == 2
    assert [v["vehicle_id"] for v in store.list_vehicles()] == ["AUV-01"]
    assert list((store.home / "tmp").iterdir()) == []
    assert len(store.trials.ingest_many([source("AUV-01", 3), source("AUV-02", 4)])) == 2  # without it: stored
    assert store.trials.list()[1] == 4


def test_a_conflict_found_in_the_transaction_takes_out_every_row_and_file(store):
    stored = store.trials.ingest_many([source("AUV-01", 1)])[0]
    with pytest.raises(ConflictError) as info:
        store.trials.ingest_many([source("AUV-02", 2), source("AUV-02", 3), source("AUV-02", 1)])
    assert f"already stored as trial {stored.trial_id} of vehicle AUV-01" in str(info.value)
    assert [r.trial_id for r in store.trials.list()[0]] == [stored.trial_id]
    assert trial_folders(store) == [store.home / "trials" / "vehicle=AUV-01" / f"trial={stored.trial_id}"]
    assert [v["vehicle_id"] for v in store.list_vehicles()] == ["AUV-01"]
    assert list((store.home / "tmp").iterdir()) == []
    assert check_store(store.home).ok


def test_the_same_bytes_for_two_vehicles_in_one_call_are_refused(store):
    with pytest.raises(ConflictError, match="a log belongs to one vehicle"):
        store.trials.ingest_many([source("AUV-01", 1), source("AUV-01", 7), source("AUV-02", 7)])
    assert_nothing_stored(store)
    assert trial_folders(store) == []


def test_counts_of_another_scale_in_the_same_call_are_refused(store):
    with pytest.raises(IngestError) as info:
        store.trials.ingest_many([source("AUV-01", 1), source("AUV-01", 2), source("AUV-01", 3, scale=3.0)])
    assert info.value.code == "counts_mixed" and "AUV-01-3.parquet" in str(info.value)
    assert_nothing_stored(store)
    # the scale of the vehicle's trials already stored counts too
    store.trials.ingest_many([source("AUV-01", 1)])
    with pytest.raises(IngestError, match="counts_mixed|same vehicle and sensor"):
        store.trials.ingest_many([source("AUV-01", 4, scale=0.3)])
    assert store.trials.list()[1] == 1
    assert store.trials.ingest_many([source("AUV-02", 4, scale=0.3)])[0].created  # another vehicle: its own scale


def test_a_wrong_fact_is_refused_before_anything_is_staged(store):
    with pytest.raises(StoreError, match="trial kind must be one of"):
        store.trials.ingest_many([source("AUV-01", 1), TrialSource("AUV-01", "spin", table=table(2))])
    with pytest.raises(StoreError, match="exactly one"):
        store.trials.ingest_many([TrialSource("AUV-01", "calibration")])
    with pytest.raises(StoreError, match="content_hash"):
        store.trials.ingest_many([TrialSource("AUV-01", "calibration", table=table(3), content_hash="ABC")])
    assert_nothing_stored(store)
    assert store.trials.ingest_many([]) == []
