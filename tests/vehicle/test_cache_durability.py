"""Durability of the vehicle's coefficient cache write (vehicle/client.py's ``atomic_write``, issue 27).

The vehicle steers by the cached document after a reboot, so a crash (``os._exit`` in a real
child process) just before each step of the write — each open, write, half-written write,
fsync, rename — must leave the cached document old or new, never empty or a mix; and the new
bytes are fsynced before the rename and the folder after it, for a power cut. A plain
``path.write_bytes`` fails both tests (checked by replacing the function's body with one).
"""

from __future__ import annotations

from tests.crash_steps import assert_durable_order, assert_old_or_new, completed_steps, crash_at_every_step

OLD = b'{"vehicle_id": "AUV-01", "version": 4}' * 40
NEW = b'{"vehicle_id": "AUV-01", "version": 5}' * 60


def test_a_crash_at_every_step_of_the_cache_write_leaves_the_old_document_or_the_new(tmp_path):
    target = tmp_path / "AUV-01.json"
    outcomes, final = crash_at_every_step("vehicle.client", "atomic_write", target, OLD, NEW)
    assert final == NEW
    assert_old_or_new(outcomes, OLD, NEW)
    assert len(outcomes) >= 5  # open, write, half a write, fsync, rename at least
    assert any(o.content == OLD for o in outcomes)


def test_the_cache_write_fsyncs_the_bytes_before_the_rename_and_the_folder_after(tmp_path):
    target = tmp_path / "AUV-01.meta.json"
    target.write_bytes(OLD)
    assert_durable_order(completed_steps("vehicle.client", "atomic_write", target, NEW), target)
    assert target.read_bytes() == NEW
