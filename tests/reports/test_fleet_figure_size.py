"""The fleet page of a large fleet (issue 28): the figure draws the worst FIGURE_VEHICLES
vehicles, the table lists every one."""

from __future__ import annotations

import struct

from reports.fleet import FIGURE_VEHICLES, fleet_figures, fleet_report_html


def _summary(n: int) -> list[dict]:
    return [{"vehicle_id": f"AUV-{i:04d}", "version": 1, "published_at": "2026-12-01T00:00:00Z",
             "validation_heading_rms_deg": 0.5 + i / 1000} for i in range(n)]


def _png_size(png: bytes) -> tuple[int, int]:
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", png[16:24])


def test_a_large_fleet_draws_its_worst_vehicles_and_lists_them_all():
    now = "2026-12-14T00:00:00Z"
    many, few = _summary(3 * FIGURE_VEHICLES), _summary(FIGURE_VEHICLES)
    assert _png_size(fleet_figures(many, now=now)["fleet"]) == _png_size(fleet_figures(few, now=now)["fleet"])
    assert _png_size(fleet_figures(_summary(5), now=now)["fleet"])[1] < _png_size(fleet_figures(few, now=now)["fleet"])[1]
    html = fleet_report_html(many, now=now)
    assert all(f"AUV-{i:04d}" in html for i in range(3 * FIGURE_VEHICLES))  # every vehicle in the table
    assert f"The {FIGURE_VEHICLES} worst of the {3 * FIGURE_VEHICLES} rows of the table" in html
    assert "worst of the" not in fleet_report_html(few, now=now)
