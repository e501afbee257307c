"""Champion and challenger in the reports (issue 17): the comparison that decided whether a new
version replaced the one in service, and the candidates awaiting an engineer.

The comparison is the ``quality.champion_comparison`` section of a version's document
(:mod:`fleet.publication`): both versions' heading RMS [deg] and |H| RMS [nT] on each data
set, the tolerance and the outcome.

May import: reports._html, the standard library.
"""

from __future__ import annotations

from reports._html import badge, esc, fmt, table


def _d(v) -> dict:
    return v if isinstance(v, dict) else {}


def comparison_of(document: dict | None) -> dict | None:
    """The champion/challenger comparison of a version's document, or None (a first version,
    or one made before issue 17)."""
    found = _d(_d(document).get("quality")).get("champion_comparison")
    return found if isinstance(found, dict) else None


def comparison_html(comparison: dict, version=None) -> str:
    """A verdict line and the table of both versions' figures on every data set."""
    outcome = comparison.get("outcome")
    champion = comparison.get("champion_version")
    new = "this version" if version is None else f"version {esc(version)}"
    if outcome == "candidate":
        head = (f'<div class="verdict warn"><h3>{badge("candidate", "warn")} {new} is not served: it does not '
                f"beat version {esc(champion)} in service</h3><p>{esc(comparison.get('summary'))}. Publish it "
                f"with <code>magcal publish --vehicle V --version N --reason TEXT</code> or reject it with "
                f"<code>magcal reject --vehicle V --version N --reason TEXT</code>.</p></div>")
    else:
        head = (f'<div class="verdict ok"><h3>{new} replaced version {esc(champion)}</h3>'
                f"<p>{esc(comparison.get('summary'))}.</p></div>")
    rows = []
    for d in comparison.get("datasets") or []:
        ch, new_fig = _d(d.get("champion")), _d(d.get("challenger"))
        rows.append([esc(d.get("kind")), f'<span class="mono">{esc(d.get("trial_id"))}</span>',
                     esc(fmt(new_fig.get("heading_rms_deg"), 3)), esc(fmt(ch.get("heading_rms_deg"), 3)),
                     esc(fmt(new_fig.get("total_rms_nT"), 1)), esc(fmt(ch.get("total_rms_nT"), 1)),
                     esc("yes" if d.get("course_corrected_for_current") else "no"), esc(d.get("note") or "")])
    figures = table([f"data set", "trial", f"heading RMS [deg], {comparison.get('challenger_model')} (new)",
                     f"heading RMS [deg], v{champion} {comparison.get('champion_model')}",
                     "|H| RMS [nT], new", f"|H| RMS [nT], v{champion}", "course corrected for current", "note"],
                    rows, numeric=(2, 3, 4, 5))
    note = (f'<p class="note">Tolerance: {esc(fmt(comparison.get("tolerance_deg"), 3))} deg of heading RMS '
            f'({esc(fmt(comparison.get("tolerance_nT"), 1))} nT of |H| RMS where no data set has GPS course). '
            f"Reference: {esc(comparison.get('reference'))}.</p>")
    return head + figures + note


def candidates_html(rows: list[dict]) -> str:
    """The candidate versions of a vehicle's history (version rows with status 'candidate')."""
    out = []
    for r in rows:
        comparison = comparison_of(r.get("document"))
        out.append(comparison_html(comparison, r.get("version")) if comparison else
                   f'<p>{badge("candidate", "warn")} version {esc(r.get("version"))}</p>')
    return "".join(out)


__all__ = ["comparison_of", "comparison_html", "candidates_html"]
