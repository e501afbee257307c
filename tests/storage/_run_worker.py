"""A process that creates (or claims) a calibration run and then stays busy until killed (run as a script).

``python _run_worker.py HOME create VEHICLE`` or ``... HOME claim RUN_ID``: prints the run id on
one line once the run is recorded, then sleeps; ``... HOME upload -`` leaves a temporary named
as the API server names an upload it is receiving in ``tmp/``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from storage.store import Store  # noqa: E402


def main(argv: list[str]) -> None:
    home, action, arg = argv
    store = Store.open(home)
    if action == "create":
        run_id = store.runs.create(arg, inputs={"trials": {}}, parameters={})
    elif action == "claim":
        run_id = arg
        store.runs.claim(run_id)
    elif action == "upload":  # named exactly as the API server names an upload being received
        from services.api.trials import _upload_path
        _upload_path(Path(home)).write_bytes(b"time,mag_x\n")
        run_id = "-"
    else:
        raise SystemExit(f"unknown action {action}")
    print(run_id, flush=True)
    while True:
        time.sleep(0.2)


if __name__ == "__main__":
    main(sys.argv[1:])
