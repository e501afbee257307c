"""Run MBARI/CoMPAS magyc's spin-test calibrators on exported data (for bench/bench_models.py).

Runs inside magyc's own virtual environment (it pins numpy < 2), so it imports numpy and magyc
only, never the project's package:

    <magyc-venv>/bin/python bench/magyc_runner.py in.npz out.json

``in.npz`` holds ``mag`` (n, 3) — the readings to fit (the spin test's and the out-and-back
run's), pre-scaled by one scalar to about a gauss — ``reference_G`` (3,) — the IGRF at the site, North-East-Down [G] — and
``noise_G`` — the measurement noise [G]. ``out.json`` maps each method to
``{"hard_iron": [3], "soft_iron": [[3]×3] | null, "seconds": float}`` or ``{"error": "..."}``.
magyc's convention: calibrated = inv(soft_iron) · (raw − hard_iron).

TWOSTEP (Alonso & Shuster 2002), the sphere fit and the ellipsoid fit need only magnetometer
data; magyc's own MAGYC-LS/NLS/BFG/IFG methods also need the gyroscope's angular rate, which
the trial logs (docs/trial-log.md) do not carry, so they are not run.
"""

from __future__ import annotations

import json
import sys
import time
import traceback


def main(argv) -> int:
    import numpy as np
    import magyc

    src, dst = argv[0], argv[1]
    data = np.load(src)
    mag = np.asarray(data["mag"], dtype=float)
    ref = np.asarray(data["reference_G"], dtype=float)
    noise = float(data["noise_G"])
    out = {"magyc_version": getattr(magyc, "__version__", "1.0.0"), "numpy_version": np.__version__}
    calls = {
        "twostep": lambda: magyc.twostep_hsi(mag, ref, max_iterations=2000, measurement_noise_std=noise)[:2],
        "sphere": lambda: (magyc.sphere_fit(mag)[0], None),
        "ellipsoid": lambda: magyc.ellipsoid_fit(mag)[:2],
    }
    for name, call in calls.items():
        started = time.perf_counter()
        try:
            hard, soft = call()
            out[name] = {"hard_iron": np.asarray(hard, dtype=float).ravel().tolist(),
                         "soft_iron": None if soft is None else np.asarray(soft, dtype=float).tolist(),
                         "seconds": time.perf_counter() - started}
        except Exception as e:  # report, never fake: the benchmark prints the reason
            out[name] = {"error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc(limit=3)}
    with open(dst, "w") as fh:
        json.dump(out, fh)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
