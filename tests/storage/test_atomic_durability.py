"""Durability of the store's file replacement (storage/atomic.py, issue 27 item 1).

A crash (``os._exit`` in a real child process: no clean-up runs) just before each step of
:func:`storage.atomic.atomic_write_bytes` — each open, write, half-written write, fsync, rename —
leaves the file with its old content or its new one, never empty or a mix; and the new bytes are
fsynced before the rename that shows them and the folder after, for a power cut. A plain
``path.write_bytes`` fails both tests (checked by replacing the function's body with one).
"""

from __future__ import annotations

from tests.crash_steps import assert_durable_order, assert_old_or_new, completed_steps, crash_at_every_step

OLD = b'{"version": 1, "coefficients": "old"}\n' * 50
NEW = b'{"version": 2, "coefficients": "new"}\n' * 80


def test_a_crash_at_every_step_leaves_the_old_file_or_the_new(tmp_path):
    target = tmp_path / "vehicles" / "AUV-01.json"
    target.parent.mkdir()
    outcomes, final = crash_at_every_step("storage.atomic", "atomic_write_bytes", target, OLD, NEW)
    assert final == NEW
    assert_old_or_new(outcomes, OLD, NEW)
    assert len(outcomes) >= 5  # open, write, half a write, fsync, rename at least
    assert any(o.content == OLD for o in outcomes)


def test_a_crash_on_a_first_write_leaves_no_file_or_the_whole_one(tmp_path):
    target = tmp_path / "versions" / "3.json"
    target.parent.mkdir()
    outcomes, final = crash_at_every_step("storage.atomic", "atomic_write_bytes", target, None, NEW)
    assert final == NEW
    assert_old_or_new(outcomes, None, NEW)


def test_the_new_bytes_are_fsynced_before_the_rename_and_the_folder_after(tmp_path):
    target = tmp_path / "AUV-01.json"
    target.write_bytes(OLD)
    assert_durable_order(completed_steps("storage.atomic", "atomic_write_bytes", target, NEW), target)
    assert target.read_bytes() == NEW
