"""Submitting without a worker (pipelines/submission.py, pipelines/automation.py): refused with
the code ``worker_unavailable``, nothing started, no run left running; and each store's worker
takes only its own store's flows. The submitted path itself runs against a real ``magcal up``
in tests/services/test_up_submitted.py and test_up_worker_killed.py.
"""

from __future__ import annotations

import pytest

from storage.store import Store


@pytest.fixture
def no_prefect_server():
    """No PREFECT_API_URL in this process's Prefect settings (as with no ``magcal up`` found)."""
    from prefect.settings import PREFECT_API_URL, temporary_settings

    with temporary_settings(restore_defaults={PREFECT_API_URL}):
        yield


@pytest.fixture
def store_with_a_set(tmp_path, axis_aligned_set):
    _, files = axis_aligned_set
    store = Store.open(tmp_path / "home")
    ids = {kind: store.trials.ingest_file(files[kind], vehicle_id="AUV-13", kind=kind).trial_id
           for kind in ("calibration", "out_and_back", "validation")}
    return store, ids


def test_without_a_worker_a_calibration_is_refused_and_no_run_is_created(store_with_a_set, no_prefect_server):
    from pipelines.automation import start_calibration
    from pipelines.submission import WorkerUnavailableError

    store, _ = store_with_a_set
    with pytest.raises(WorkerUnavailableError) as raised:
        start_calibration(store.home, "AUV-13")
    assert raised.value.code == "worker_unavailable"
    assert str(raised.value) == (f"calibration of AUV-13 not started: no worker serves {store.home}: PREFECT_API_URL "
                                 "is unset; start `magcal up` on this store, or `magcal worker` with PREFECT_API_URL set")
    assert store.runs.list(vehicle_id="AUV-13") == ([], 0)


def test_a_bad_request_is_refused_before_the_worker_is_asked(store_with_a_set, no_prefect_server):
    """The request's own refusal comes first, with or without a worker (the API's 4xx before its 503)."""
    from pipelines.automation import start_calibration
    from storage.errors import NotFoundError

    store, ids = store_with_a_set
    with pytest.raises(NotFoundError):
        start_calibration(store.home, "AUV-99")
    with pytest.raises(ValueError, match="is a validation trial, not a calibration trial"):
        start_calibration(store.home, "AUV-13", {"calibration": ids["validation"]})
    assert store.runs.list() == ([], 0)


def test_run_submitted_without_a_worker_fails_the_run_it_was_given(store_with_a_set, no_prefect_server):
    """The CLI's way: the run is created first; a submission that cannot happen does not leave it running."""
    from pipelines.automation import create_calibration_run, prepare_calibration
    from pipelines.submission import WorkerUnavailableError, run_submitted

    store, _ = store_with_a_set
    prepared = prepare_calibration(store, "AUV-13")
    run_id = create_calibration_run(prepared)
    lines = []
    with pytest.raises(WorkerUnavailableError, match="^calibrate not submitted: no worker serves "):
        run_submitted(store.home, prepared.flow_name, prepared.flow_parameters(run_id), lines.append)
    assert lines == []
    run = store.runs.get(run_id)
    assert run["status"] == "failed" and run["error"].startswith(
        "the flow calibrate could not be submitted: WorkerUnavailableError: "), run


def test_an_upload_without_a_worker_is_stored_not_processed_and_says_so(store_with_a_set, no_prefect_server):
    from pipelines.automation import on_trials_ingested
    from pipelines.submission import WorkerUnavailableError

    store, ids = store_with_a_set
    with pytest.raises(WorkerUnavailableError) as raised:
        on_trials_ingested(store.home, [ids["calibration"], ids["out_and_back"]])
    assert str(raised.value).startswith(f"trial(s) {ids['calibration']}, {ids['out_and_back']} stored but not "
                                        f"processed: no worker serves {store.home}: PREFECT_API_URL is unset")
    assert store.trials.get(ids["out_and_back"]).vehicle_id == "AUV-13"
    assert store.versions.list("AUV-13") == [] and not (store.home / "logs").exists()


def test_each_store_has_its_own_background_task(tmp_path):
    """Prefect hands a background task run to the workers subscribed to its task's key: a
    worker serving one store must never take another store's flow."""
    from pipelines.names import SERVED_FLOWS
    from pipelines.submission import submit, submitted_flow_task

    one, two = submitted_flow_task(tmp_path / "one"), submitted_flow_task(tmp_path / "two")
    assert one.task_key != two.task_key
    assert submitted_flow_task(tmp_path / "one").task_key == one.task_key  # the caller's and the worker's agree
    # The task worker serves a copy with its own options: the key must survive it.
    assert one.with_options(persist_result=True).task_key == one.task_key
    with pytest.raises(ValueError, match="flow_name must be one of "):
        submit(tmp_path / "one", "calibrate_vehicle", {})  # the retired name of the swing level's flow
    assert "calibrate" in SERVED_FLOWS
