"""Issue 14 item 3: a drift check is flagged by its reasons' codes, not by their messages."""

from __future__ import annotations

import dataclasses


def reworded(text: str) -> str:
    return "".join(reversed(text)).upper() + " (reworded)"


def test_rewording_drift_messages_moves_no_drift_flag():
    from fleet.drift_check import drift_flagged, drift_verdict
    from config.settings import MagcalSettings

    settings = MagcalSettings()
    cases = {"heading": {"heading_rms_deg": settings.drift_max_heading_rms_deg * 3, "total_rms_error_nT": 10.0},
             "field": {"heading_rms_deg": 0.1, "total_rms_error_nT": settings.drift_max_total_rms_nt * 3},
             "no_heading": {"heading_rms_deg": float("nan"), "total_rms_error_nT": 10.0},
             "fine": {"heading_rms_deg": 0.1, "total_rms_error_nT": 10.0}}
    expected = {"heading": (True, ["drift_heading_rms"]), "field": (True, ["drift_total_rms"]),
                "no_heading": (False, ["drift_no_heading_check"]), "fine": (False, [])}
    for name, metrics in cases.items():
        flagged, reasons = drift_verdict(metrics, settings)
        assert (flagged, [r.code for r in reasons]) == expected[name], name
        assert drift_flagged([dataclasses.replace(r, message=reworded(r.message)) for r in reasons]) == flagged, name
    heading = drift_verdict(cases["heading"], settings)[1][0]
    assert heading.value == 3 * settings.drift_max_heading_rms_deg and heading.limit == settings.drift_max_heading_rms_deg
