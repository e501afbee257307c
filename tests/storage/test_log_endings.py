"""Logs as loggers end them (issue 24 item 1): a DataFlash or telemetry log cut inside its last
message is ingested without that message; one cut inside its header is refused as truncated.

The logs are written here (storage.dataflash_writer, two compasses as ArduPilot logs them: MAG
with I = 0 and I = 1), then cut at 4096-byte block boundaries — how a vehicle powered off ends
its log — and at random offsets. The count of MAG samples read is compared with pymavlink's own
reader (DFReader, message by message) for the same compass instance.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest

from storage_helpers import REPO, assert_nothing_stored
from test_mavlink import simulate as simulate_20hz, write_tlog
from fleet.apply import apply_to_file
from calibration.simulate import TrialSettings, VehicleTruth, simulate_spin_test
from storage import IngestError
from storage.dataflash_writer import write_dataflash
from storage.formats import ingest_path
from storage.mavlink import read_log

BLOCK_BYTES = 4096
SECOND_COMPASS_MG = (12.0, -7.0, 5.0)


@pytest.fixture(scope="module")
def full_log(tmp_path_factory):
    """A 2-minute spin test at 10 Hz as a .BIN with two compasses, and its bytes."""
    truth = VehicleTruth(bias=(120.0, -80.0, 40.0), scale=(0.0101, 0.0099, 0.0100), noise_sensor_units=0.3,
                         units="mG")
    trial = simulate_spin_test(truth, TrialSettings(rate_hz=10.0, seed=4), duration_s=120.0).trial
    path = tmp_path_factory.mktemp("endings") / "full.BIN"
    write_dataflash(path, trial, onboard_offsets_mG=(-100.0, 70.0, -30.0), extra_compasses={1: SECOND_COMPASS_MG})
    return path.read_bytes()


def pymavlink_mag_count(path, instance: int) -> int:
    """MAG messages of compass ``instance`` as pymavlink's DataFlash reader returns them."""
    from pymavlink import DFReader

    with open(os.devnull, "w") as null, contextlib.redirect_stderr(null):
        reader = DFReader.DFReader_binary(str(path), zero_time_base=True)
        n = 0
        while (m := reader.recv_match(type="MAG")) is not None:
            n += int(m.I == instance)
    return n


def cut_offsets(n_bytes: int) -> list[int]:
    blocks = [k * BLOCK_BYTES for k in (3, 7, 20, n_bytes // BLOCK_BYTES - 1)]
    rng = np.random.default_rng(24)
    return blocks + [int(v) for v in rng.integers(BLOCK_BYTES, n_bytes - 1, 6)]


def test_cut_logs_keep_every_whole_mag_sample_of_each_compass(tmp_path, full_log):
    cut_mid_message = 0
    for offset in cut_offsets(len(full_log)):
        path = tmp_path / f"cut-{offset}.BIN"
        path.write_bytes(full_log[:offset])
        for instance in (0, 1):
            table, metadata = read_log(path, compass=instance)
            assert table.num_rows == pymavlink_mag_count(path, instance) > 0, (offset, instance)
        dropped = metadata["tail_dropped_bytes"]
        assert 0 <= dropped < 100  # less than one message: nothing whole is lost
        codes = [w["code"] for w in metadata["warnings"]]
        assert ("log_tail_dropped" in codes) == (dropped > 0)
        cut_mid_message += dropped > 0
    assert cut_mid_message >= 6  # the cuts did fall inside messages


def test_a_block_cut_log_is_stored_with_one_line_saying_what_was_dropped(store, tmp_path, full_log):
    path = tmp_path / "powered-off.BIN"
    path.write_bytes(full_log[:BLOCK_BYTES * 40])
    record = ingest_path(store, path, vehicle_id="ROV-01", kind="calibration", compass=0)
    assert record.n_rows == pymavlink_mag_count(path, 0)
    warning = next(w for w in record.metadata["warnings"] if w["code"] == "log_tail_dropped")
    dropped = record.metadata["tail_dropped_bytes"]
    assert dropped > 0 and f"its {dropped} byte(s) were dropped" in warning["message"]
    assert "\n" not in warning["message"]


def test_a_log_cut_inside_its_header_is_refused_as_truncated(store, tmp_path, full_log):
    for offset in (2, 3, 100, 400):  # inside the FMT definitions (89 bytes each)
        path = tmp_path / f"header-{offset}.BIN"
        path.write_bytes(full_log[:offset])
        with pytest.raises(IngestError) as info:
            ingest_path(store, path, vehicle_id="ROV-01", kind="calibration")
        assert info.value.code == "log_truncated", (offset, str(info.value))
        assert "is truncated inside its header" in str(info.value) and "\n" not in str(info.value)
    assert_nothing_stored(store)


def test_damage_inside_a_cut_log_keeps_its_own_refusal(store, tmp_path, full_log):
    data = bytearray(full_log[:BLOCK_BYTES * 30])
    start = data.find(b"\xa3\x95", len(data) // 2)
    data[start:start + 40] = np.random.default_rng(0).integers(0, 256, 40, dtype=np.uint8).tobytes()
    path = tmp_path / "damaged.BIN"
    path.write_bytes(bytes(data))
    with pytest.raises(IngestError, match="is corrupt"):
        ingest_path(store, path, vehicle_id="ROV-01", kind="calibration")
    assert_nothing_stored(store)


def test_a_tlog_cut_inside_its_last_packet_loses_only_that_packet(store, tmp_path):
    whole = write_tlog(tmp_path / "whole.tlog", simulate_20hz(duration_s=60.0))
    data = whole.read_bytes()
    full_table, _ = read_log(whole)
    for cut in (5, 11, 30):
        path = tmp_path / f"cut-{cut}.tlog"
        path.write_bytes(data[:-cut])
        table, metadata = read_log(path)
        assert full_table.num_rows - 1 <= table.num_rows <= full_table.num_rows
        assert 0 < metadata["tail_dropped_bytes"] < 64
        assert "log_tail_dropped" in [w["code"] for w in metadata["warnings"]]
    first = tmp_path / "first.tlog"
    first.write_bytes(data[:15])
    with pytest.raises(IngestError) as info:
        ingest_path(store, first, vehicle_id="ROV-01", kind="calibration")
    assert info.value.code == "log_truncated"
    assert_nothing_stored(store)


def test_magcal_ingest_prints_the_dropped_bytes_in_one_line(tmp_path, full_log):
    path = tmp_path / "00000007.BIN"
    path.write_bytes(full_log[:BLOCK_BYTES * 25])
    proc = subprocess.run([sys.executable, "-m", "services.cli", "ingest", str(path), "--vehicle", "ROV-01", "--kind",
                           "calibration", "--compass", "0", "--home", str(tmp_path / "home")],
                          capture_output=True, text=True, timeout=180, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    dropped = [line for line in proc.stderr.splitlines() if "were dropped" in line]
    assert len(dropped) == 1 and dropped[0].startswith("magcal: 00000007.BIN: the log ends inside its last message")
    assert "Traceback" not in proc.stderr


def test_apply_reads_a_tlog_and_a_bin_as_ingest_does(tmp_path, full_log):
    """Issue 24: `magcal apply` reads .BIN / .tlog with ingest's reader (mG), converted to the document's nT."""
    doc = {"model": "axis-aligned", "bias": [0.0, 0.0, 0.0], "scale": [1.0, 1.0, 1.0], "raw_units": "nT"}
    tlog = write_tlog(tmp_path / "dive.tlog", simulate_20hz(duration_s=30.0))
    binary = tmp_path / "cut.BIN"
    binary.write_bytes(full_log[:BLOCK_BYTES * 12 + 5])
    for path, compass in ((tlog, 1), (binary, 1), (binary, None)):
        table, _ = read_log(path, compass=compass)
        rows = apply_to_file(doc, path, tmp_path / "out.parquet", compass=compass)
        out = pq.read_table(tmp_path / "out.parquet")
        assert rows == table.num_rows == out.num_rows
        raw_mG = np.column_stack([table.column(c).to_numpy() for c in ("mag_x", "mag_y", "mag_z")])
        np.testing.assert_allclose(out.column("field_total_nT").to_numpy(), 100.0 * np.linalg.norm(raw_mG, axis=1),
                                   rtol=1e-12)
    with pytest.raises(IngestError, match="magnetometer is in mG, not 'uT'"):
        apply_to_file(doc, binary, tmp_path / "x.parquet", raw_units="uT")
