"""The publication decision itself (pipelines/publication.py's ``decide``), on figures alone.

A challenger is published when on every data set where both versions have a heading figure its
heading RMS is at most ``tolerance_deg`` worse than the champion's; without any heading figure
the |H| RMS decides with ``tolerance_nT``; with nothing to compare it is a candidate. The limits
are inclusive ("at most"), and each outcome's summary names the figures.
"""

from __future__ import annotations

import math

from fleet.publication import decide


def _row(kind, trial_id, champion, challenger, note=None) -> dict:
    row = {"kind": kind, "trial_id": trial_id, "champion": champion, "challenger": challenger}
    if note is not None:
        row["note"] = note
    return row


def _figures(heading_rms_deg, total_rms_nT=50.0) -> dict:
    return {"heading_rms_deg": heading_rms_deg, "total_rms_nT": total_rms_nT, "n_heading_samples": 100}


def test_a_challenger_within_the_heading_tolerance_is_published():
    rows = [_row("validation", "trl_v", _figures(0.40), _figures(0.45))]
    outcome, summary = decide(rows, 0.05, 10.0, 3)
    assert outcome == "published"
    assert summary == ("not worse than version 3 beyond 0.05 deg "
                       "(validation trl_v: heading RMS 0.450 deg vs 0.400 deg)")


def test_a_challenger_just_beyond_the_heading_tolerance_is_a_candidate():
    rows = [_row("validation", "trl_v", _figures(0.40), _figures(0.4501))]
    outcome, summary = decide(rows, 0.05, 10.0, 3)
    assert outcome == "candidate"
    assert summary.startswith("worse than version 3 in service beyond 0.05 deg (validation trl_v: heading RMS "
                              "0.450 deg vs 0.400 deg): kept as a candidate")


def test_every_data_set_must_hold_and_a_better_one_does_not_excuse_a_worse():
    rows = [_row("validation", "trl_v", _figures(0.50), _figures(0.30)),
            _row("mission", "trl_m", _figures(0.30), _figures(0.60))]
    outcome, summary = decide(rows, 0.1, 10.0, 7)
    assert outcome == "candidate"
    assert "validation trl_v: heading RMS 0.300 deg vs 0.500 deg; mission trl_m: heading RMS 0.600 deg vs 0.300 deg" \
        in summary
    assert decide(rows[:1], 0.1, 10.0, 7)[0] == "published"


def test_heading_figures_decide_whenever_one_data_set_has_them():
    # The |H| RMS is far worse, but a heading figure exists: the heading decides.
    rows = [_row("validation", "trl_v", _figures(0.4, 10.0), _figures(0.4, 500.0)),
            _row("mission", "trl_m", _figures(None, 10.0), _figures(None, 500.0))]
    outcome, summary = decide(rows, 0.05, 10.0, 2)
    assert outcome == "published" and "|H|" not in summary and "mission" not in summary


def test_without_heading_figures_the_field_intensity_decides_with_its_own_tolerance():
    rows = [_row("mission", "trl_m", _figures(None, 40.0), _figures(math.nan, 50.0))]
    outcome, summary = decide(rows, 0.05, 10.0, 4)
    assert outcome == "published"
    assert summary == ("not worse than version 4 beyond 10 nT "
                       "(mission trl_m: |H| RMS 50.0 nT vs 40.0 nT (no GPS course))")
    rows = [_row("mission", "trl_m", _figures(None, 40.0), _figures(None, 50.5))]
    outcome, summary = decide(rows, 0.05, 10.0, 4)
    assert outcome == "candidate" and "beyond 10 nT" in summary and "50.5 nT vs 40.0 nT" in summary


def test_a_heading_figure_of_one_version_only_is_not_a_comparison():
    rows = [_row("validation", "trl_v", _figures(math.inf, 40.0), _figures(0.3, 45.0))]
    outcome, summary = decide(rows, 0.05, 10.0, 4)
    assert outcome == "published" and "|H| RMS 45.0 nT vs 40.0 nT" in summary


def test_nothing_to_compare_is_a_candidate_that_says_why():
    rows = [_row("validation", "trl_v", None, _figures(0.3), note="the champion was fitted on readings in mG"),
            _row("mission", "trl_m", None, _figures(0.3))]
    outcome, summary = decide(rows, 0.05, 10.0, 9)
    assert outcome == "candidate"
    assert summary == ("could not be compared with version 9 in service "
                       "(the champion was fitted on readings in mG): an engineer decides")
    assert decide([], 0.05, 10.0, 9) == ("candidate", "could not be compared with version 9 in service: "
                                                      "an engineer decides")
