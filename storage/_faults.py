"""Test-only fault points: make a process stop inside a critical section so a test can kill it.

``MAGCAL_TEST_HOOK=<name>`` makes :func:`hook` write ``<home>/.hook-<name>`` and then sleep, so
the test waits for the marker and sends SIGKILL while the process is exactly there. Unset (as in
production) a hook costs one dictionary look-up.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

ENV = "MAGCAL_TEST_HOOK"


def hook(name: str, home: Path) -> None:
    if os.environ.get(ENV) != name:
        return
    marker = Path(home) / f".hook-{name}"
    marker.write_text(str(os.getpid()))
    time.sleep(float(os.environ.get("MAGCAL_TEST_HOOK_SLEEP", "60")))
