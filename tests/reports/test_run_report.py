"""The run report: figure data equal the step outputs, every section renders, refusals show."""

import base64
from html import escape as html_escape
import re
import struct

import numpy as np
import pytest

from reports import run_report as R

SECTIONS = ("verdict", "run", "magnitude", "navigation", "heading", "clouds", "table2", "coefficients", "gates",
            "validation")


def png_images(html):
    """Decoded PNGs of every <img> (data URIs only: anything else fails the test)."""
    srcs = re.findall(r'<img [^>]*src="([^"]*)"', html)
    out = []
    for src in srcs:
        assert src.startswith("data:image/png;base64,"), src[:60]
        data = base64.b64decode(src.split(",", 1)[1], validate=True)
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
        width, height = struct.unpack(">II", data[16:24])
        assert width > 200 and height > 100
        out.append(data)
    return out


def _typed_outputs(result, step: str):
    """A step's typed outputs as the run record holds them (calibration.record)."""
    from calibration.method import run_record
    return run_record(result, vehicle_id="-").outputs(step)


def test_convergence_series_equals_the_passes(steel_hull):
    result, _ = steel_hull
    series = R.convergence_series(_typed_outputs(result, "backstep").result)
    passes = result.backstep.result.passes
    assert len(passes) > 1, "the steel-hull preset should need back-stepping passes"
    np.testing.assert_array_equal(series["index"], [p.index for p in passes])
    np.testing.assert_allclose(series["step_nT"], [p.step_nT for p in passes])
    np.testing.assert_allclose(series["sz"], [p.scale[2] for p in passes])
    np.testing.assert_allclose(series["bz"], [p.bias[2] for p in passes])
    assert series["tolerance_nT"] == result.backstep.result.tolerance_nT
    empty = R.convergence_series(None)  # no back-stepping: no passes, the default tolerance
    assert empty["index"].size == 0 and empty["tolerance_nT"] == 20.0


def test_swing_curve_is_eq19():
    terms = {"A": 0.14199, "B": -0.01101, "C": 0.01071, "D": 0.0061, "E": 0.05528}  # paper Table 7
    psi = np.linspace(0, 360, 73)
    r = np.radians(psi)
    expected = np.degrees(terms["A"] + terms["B"] * np.sin(r) + terms["C"] * np.cos(r)
                          + terms["D"] * np.sin(2 * r) + terms["E"] * np.cos(2 * r))
    np.testing.assert_allclose(R.swing_curve_deg(terms, psi), expected)
    np.testing.assert_allclose(R.swing_curve_deg({"A": 0.1}, psi), np.degrees(0.1))


def test_table2_rows_equal_the_windows(steel_hull):
    result, _ = steel_hull
    sphere = _typed_outputs(result, "sphere_fit")
    labels, rows = R.table2_rows(sphere.windows, sphere.reference)
    assert labels == [w.label for w in result.sphere.windows] and labels[-1] == "whole"
    by_name = {r[0]: r[1:] for r in rows}
    for k, w in enumerate(result.sphere.windows):
        if w.fit is not None:
            assert by_name["bz [sensor units]"][k] == w.fit.bias[2]
            assert by_name["sy [sensor units/nT]"][k] == w.fit.scale[1]
            assert by_name["excitation z [-]"][k] == w.fit.excitation[2]
        assert by_name["score: RMS vs reference [nT]"][k] == w.score_nT
        assert by_name["mean Hz^n [nT]"][k] == w.mean_vertical_nT or np.isnan(w.mean_vertical_nT)
        assert by_name["refusal"][k] == w.error
    assert by_name["mean |H| [nT]"][-1] == sphere.reference.total_nT


def test_steps_are_read_through_the_typed_record(steel_run):
    """Issue 14: one shape (a list of steps), read typed; the old tolerated shapes are refused."""
    from calibration.record import BackstepOutputs, RecordError, RunRecord, record_json
    run, _, _ = steel_run
    steps = R.run_steps(run)
    assert set(steps) == set(R.STEP_NAMES)
    assert isinstance(steps["backstep"], BackstepOutputs)
    assert record_json(steps["backstep"]) == next(s["outputs"] for s in run["steps"] if s["step"] == "backstep")
    # The report holds the typed record, whether it is given the stored JSON or the record.
    view = R.RunView(run)
    assert isinstance(view.record, RunRecord) and view.backstep == steps["backstep"]
    assert R.RunView(view.record).record == view.record
    with pytest.raises(RecordError):
        R.run_steps(dict(run, steps={s["step"]: {"outputs": s["outputs"]} for s in run["steps"]}))
    wrapped = [dict(s, outputs={"gates": s["outputs"]}) if s["step"] == "gates" else s for s in run["steps"]]
    with pytest.raises(RecordError, match=r"steps\.gates\.outputs"):
        R.run_steps(dict(run, steps=wrapped))


def test_report_has_every_section_and_valid_figures(steel_run):
    run, trials, html = steel_run
    assert html.startswith("<!DOCTYPE html>")
    for sec in SECTIONS:
        assert f'id="{sec}"' in html, sec
    images = png_images(html)
    assert len(images) == len(R.FIGURE_NAMES)
    assert set(re.findall(r'data-figure="([a-z_]+)"', html)) == set(R.FIGURE_NAMES)
    assert "could not be drawn" not in html
    # Self-contained: nothing fetched.
    assert not re.search(r'(src|href)="(https?:)?//', html)
    assert "@media print" in html
    # The run's gates, each with its reason, and the rejection at the top.
    for g in run["gates"]:
        assert g["message"].replace("'", "&#x27;") in html and f">{g['code']}</code>" in html
    assert html.index("Rejected:") < html.index('id="magnitude"')
    # The back-stepping table has one row per pass (the paper's Tables 3-6), in pass order.
    passes = run["steps"][1]["outputs"]["result"]["passes"]
    section = html[html.index("<h3>Back-stepping passes"):]
    table = section[section.index("<table"):section.index("</table>")]
    body = table[table.index("<tbody>"):]
    assert body.count("<tr") == len(passes) > 1
    first_cells = re.findall(r'<tr[^>]*><td[^>]*>([^<]*)</td>', body)
    assert first_cells == [str(p["index"]) for p in passes]
    assert "version 7" in html.lower() or "7 (rejected)" in html


def test_run_figures_are_pngs_and_no_figure_leaks(steel_run):
    import matplotlib.pyplot as plt

    run, trials, _ = steel_run
    before = plt.get_fignums()
    figs = R.run_figures(run, trials)
    assert list(figs) == list(R.FIGURE_NAMES)
    assert all(png[:8] == b"\x89PNG\r\n\x1a\n" for png in figs.values())
    assert plt.get_fignums() == before


def test_refused_run_shows_the_refusal(refused_run):
    run, trials, html, message = refused_run
    assert 'id="refusal"' in html and "Calibration refused" in html
    assert html.index("Calibration refused") < html.index('id="run"')
    assert "z axis" in message and html_escape(message) in html
    assert "No gates were evaluated" in html
    names = set(re.findall(r'data-figure="([a-z_]+)"', html))
    assert {"spin_magnitude", "spin_attitude", "field_clouds"} <= names
    assert "out_and_back_magnitude" not in names and "convergence" not in names
    assert len(png_images(html)) == len(names)
    assert "could not be drawn" not in html
    assert set(R.run_figures(run, trials)) == names


def test_partial_and_hostile_records_render_escaped():
    html = R.run_report_html({"run_id": "<script>alert(1)</script>", "vehicle_id": "AUV\"&<b>",
                              "status": "failed", "error": "bad <input> & worse",
                              "steps": [{"step": "sphere_fit", "inputs": {"trial_id": "t", "min_excitation": 0.15,
                                                                          "n_samples": 0},
                                         "outputs": {"error": "<img src=x>"}}]}, {})
    assert "<script>alert(1)</script>" not in html and "&lt;script&gt;" in html
    assert "<img src=x>" not in html and "bad &lt;input&gt; &amp; worse" in html
    assert "<img " not in html  # no trials, no figures
    assert R.run_report_html({}, {}).startswith("<!DOCTYPE html>")
    unreadable = R.run_report_html({}, {})
    assert "This run record cannot be read: run record: run: lacks the field" in unreadable and "run_id" in unreadable


def test_run_report_from_result(steel_hull):
    result, trials = steel_hull
    html = R.run_report_from_result(result, {"out_and_back": trials["out_and_back"]}, vehicle_id="AUV-02")
    names = set(re.findall(r'data-figure="([a-z_]+)"', html))
    assert "out_and_back_magnitude" in names and "spin_magnitude" not in names and "validation" not in names
    assert "Calibration run local" in html


def test_write_report_is_atomic(tmp_path):
    from reports import write_report

    path = write_report("<html>one</html>", tmp_path / "sub" / "r.html")
    write_report("<html>two</html>", path)
    assert path.read_text() == "<html>two</html>"
    assert [p.name for p in path.parent.iterdir()] == ["r.html"]


def test_table2_is_the_papers_shape_and_a_refusal_is_a_note(steel_hull):
    """Issue 27: states 1-4 as columns, the paper's nine rows first, labels that never wrap, and a
    refused window's message under the table (a long message in a cell pushed a column off-screen)."""
    import dataclasses
    import re
    import types

    result, _ = steel_hull
    sphere = _typed_outputs(result, "sphere_fit")
    message = "the roll-only phase does not excite the z axis: excitation 0.02 below the minimum 0.1 " * 3
    refused = dataclasses.replace(sphere.windows[0], fit=None, error=message)
    sphere = dataclasses.replace(sphere, windows=(refused, *sphere.windows[1:]))
    html = R._table2_section(types.SimpleNamespace(sphere=sphere))
    table = html[:html.index("</table>")]
    heads = [re.sub(r"<[^>]+>", " ", h).split() for h in re.findall(r"<th[^>]*>(.*?)</th>", table)]
    assert [h[:2] for h in heads[1:-1]] == [["state", str(k + 1)] for k in range(len(sphere.windows))]
    assert 'class="t2"' in table and message not in table and "refused (1)" in table
    assert html.count(message.strip()) == 1 and html.index(message.strip()) > html.index("</table>")
    names = [re.sub(r"<[^>]+>", "", r) for r in re.findall(r"<tr[^>]*><td[^>]*>(.*?)</td>", table)]
    assert names[:R.TABLE2_PAPER_ROWS] == ["bx [sensor units]", "by [sensor units]", "bz [sensor units]",
                                           "sx [sensor units/nT]", "sy [sensor units/nT]", "sz [sensor units/nT]",
                                           "mean Hz^n [nT]", "mean Hh^n [nT]", "mean |H| [nT]"]
    assert names[R.TABLE2_PAPER_ROWS].startswith("diagnostics")
