"""HTML building blocks of the reports: the page shell, tables, figures, number formatting.

Everything placed in a page goes through :func:`esc` (``html.escape``) or is built from
escaped parts; figures are PNG bytes embedded as ``data:`` URIs. The page needs no network.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import math

#: Inline stylesheet: screen and print (A4, figures not split across pages).
CSS = """
:root { --ok:#2e7d32; --bad:#c62828; --warn:#ef6c00; --muted:#666; --line:#d0d4da; --bg:#f6f7f9; }
* { box-sizing: border-box; }
body { font-family: "DejaVu Sans", "Helvetica Neue", Arial, sans-serif; font-size: 14px; color: #1d1f23;
       margin: 0 auto; padding: 18px 28px 40px; max-width: 1320px; background: #fff; line-height: 1.4; }
h1 { font-size: 22px; margin: 4px 0 2px; }
h2 { font-size: 17px; margin: 28px 0 8px; padding-bottom: 4px; border-bottom: 2px solid #2166ac; }
h3 { font-size: 14.5px; margin: 16px 0 6px; }
p.sub, .muted { color: var(--muted); }
p.sub { margin: 0 0 10px; }
table { border-collapse: collapse; margin: 6px 0 12px; font-size: 12.5px; max-width: 100%; }
th, td { border: 1px solid var(--line); padding: 3px 8px; text-align: left; vertical-align: top; }
th { background: var(--bg); font-weight: 600; }
td.num, th.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
tr.best td { background: #eef6ee; }
tr.fail td, td.fail { background: #fdecec; }
tr.warn td { background: #fff4e5; }
.badge { display: inline-block; padding: 1px 8px; border-radius: 10px; font-size: 12px; font-weight: 700;
         color: #fff; background: var(--muted); letter-spacing: .02em; white-space: nowrap; }
.badge.ok { background: var(--ok); } .badge.bad { background: var(--bad); } .badge.warn { background: var(--warn); }
.verdict { border: 2px solid var(--muted); border-radius: 6px; padding: 10px 14px; margin: 12px 0; }
.verdict.ok { border-color: var(--ok); background: #f1f8f1; }
.verdict.bad { border-color: var(--bad); background: #fdf0f0; }
.verdict.warn { border-color: var(--warn); background: #fff6eb; }
.verdict h2 { border: 0; margin: 0 0 4px; padding: 0; font-size: 18px; }
.verdict ul { margin: 4px 0 0 18px; padding: 0; }
.cards { display: flex; flex-wrap: wrap; gap: 10px; margin: 10px 0; }
.card { border: 1px solid var(--line); border-radius: 6px; padding: 6px 12px; min-width: 150px; background: var(--bg); }
.card .k { font-size: 11.5px; color: var(--muted); }
.card .v { font-size: 18px; font-weight: 700; font-variant-numeric: tabular-nums; }
.card.bad { border-color: var(--bad); } .card.ok { border-color: var(--ok); }
figure { margin: 10px 0 18px; page-break-inside: avoid; break-inside: avoid; }
figure img { max-width: 100%; height: auto; border: 1px solid #eceef1; display: block; }
figcaption { font-size: 12.5px; color: #333; margin-top: 4px; max-width: 1100px; }
.kv td:first-child { color: var(--muted); white-space: nowrap; }
code, .mono { font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: 12px; }
/* Long identifiers and JSON wrap rather than widen the page past the window (issue 27: no
   horizontal scroll at 1400 px; tests/reports/test_browser.py measures it). */
pre { white-space: pre-wrap; overflow-wrap: anywhere; }
.nowrap, table.t2 th, table.t2 td { white-space: nowrap; }
td { overflow-wrap: anywhere; }
td .wrap { white-space: normal; }
table.t2 tr.group td { background: var(--bg); color: var(--muted); font-size: 11.5px; }
.side { display: flex; flex-wrap: wrap; gap: 8px 28px; align-items: flex-start; }
.side > div { max-width: 100%; }
nav.toc { font-size: 12.5px; margin: 6px 0 4px; }
nav.toc a { margin-right: 12px; color: #2166ac; text-decoration: none; }
footer { margin-top: 30px; font-size: 11.5px; color: var(--muted); border-top: 1px solid var(--line); padding-top: 6px; }
.note { font-size: 12.5px; color: #444; background: var(--bg); border-left: 3px solid #9db4d0; padding: 4px 10px; margin: 6px 0; }
@page { size: A4; margin: 12mm; }
@media print {
  body { max-width: none; padding: 0; font-size: 11px; }
  nav.toc { display: none; }
  h2 { page-break-after: avoid; break-after: avoid; }
  table, .verdict, .cards { page-break-inside: avoid; break-inside: avoid; }
  figure img { border: 0; }
  a { color: inherit; text-decoration: none; }
  .verdict, .badge, tr.fail td, tr.best td, .card { -webkit-print-color-adjust: exact; print-color-adjust: exact; }
}
"""

#: Marks <body> once every image has decoded: data-images-ok="yes" (or "no") and the counts;
#: and the page's width: data-scroll-width and data-client-width [CSS px] (equal when there is no
#: horizontal scroll), data-overflow the elements whose right edge passes the window's
#: (``table@versions``: tag and section id). Read back by the browser tests through
#: ``chromium --dump-dom``; it fetches nothing.
IMAGE_CHECK_SCRIPT = """
<script>
(function () {
  function check() {
    var imgs = document.images, ok = 0, bad = [];
    for (var i = 0; i < imgs.length; i++) {
      if (imgs[i].complete && imgs[i].naturalWidth > 0) { ok++; } else { bad.push(imgs[i].alt || String(i)); }
    }
    var b = document.body;
    b.setAttribute('data-images-total', String(imgs.length));
    b.setAttribute('data-images-loaded', String(ok));
    b.setAttribute('data-images-broken', bad.join('|'));
    b.setAttribute('data-images-ok', bad.length === 0 ? 'yes' : 'no');
    var de = document.documentElement, wide = [], els = document.body.querySelectorAll('*');
    for (var j = 0; j < els.length; j++) {
      var sec = els[j].closest('section'), where = els[j].tagName.toLowerCase() + '@' + (sec ? sec.id : 'body');
      var past = els[j].getBoundingClientRect().right > de.clientWidth + 0.5;
      var spills = els[j].scrollWidth > els[j].clientWidth + 1 && getComputedStyle(els[j]).overflowX === 'visible';
      if ((past || spills) && wide.indexOf(where) < 0) { wide.push(where); }
    }
    b.setAttribute('data-scroll-width', String(de.scrollWidth));
    b.setAttribute('data-client-width', String(de.clientWidth));
    b.setAttribute('data-overflow', wide.join('|'));
  }
  if (document.readyState === 'complete') { check(); } else { window.addEventListener('load', check); }
})();
</script>
"""


def esc(value) -> str:
    """Text for HTML (``html.escape`` with quotes); None becomes an empty string."""
    return "" if value is None else html.escape(str(value), quote=True)


def is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def finite(v) -> bool:
    return is_number(v) and math.isfinite(v)


def fmt(v, digits: int = 1, unit: str = "") -> str:
    """A number for a table: fixed decimals, '—' for None or NaN, '∞' for infinities."""
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if is_number(v):
        if math.isnan(v):
            return "—"
        if math.isinf(v):
            return "∞" if v > 0 else "−∞"
        s = f"{v:,.{digits}f}" if abs(v) >= 1e4 else f"{v:.{digits}f}"
        return s.replace("-", "−") + (f" {unit}" if unit else "")
    return str(v)


def fmt_sig(v, sig: int = 5) -> str:
    """A number with ``sig`` significant digits (scale factors)."""
    if not finite(v):
        return fmt(v)
    return f"{v:.{sig}g}".replace("-", "−")


def parse_time(value) -> _dt.datetime | None:
    """An ISO string, datetime, date or Unix seconds as an aware UTC datetime; None if absent or bad."""
    if value is None or value == "":
        return None
    if isinstance(value, _dt.datetime):
        d = value
    elif isinstance(value, _dt.date):
        d = _dt.datetime(value.year, value.month, value.day)
    elif is_number(value):
        if not math.isfinite(value):
            return None
        d = _dt.datetime.fromtimestamp(float(value), _dt.timezone.utc)
    else:
        s = str(value).strip()
        if s.endswith("Z"):
            s = s[:-1] + "+00:00"
        try:
            d = _dt.datetime.fromisoformat(s)
        except ValueError:
            return None
    if d.tzinfo is None:
        d = d.replace(tzinfo=_dt.timezone.utc)  # the store's timestamps are UTC
    return d.astimezone(_dt.timezone.utc)


def fmt_time(value) -> str:
    d = parse_time(value)
    return "—" if d is None else d.strftime("%Y-%m-%d %H:%M UTC")


def utc_now() -> _dt.datetime:
    return _dt.datetime.now(_dt.timezone.utc)


def badge(text: str, kind: str = "") -> str:
    return f'<span class="badge {esc(kind)}">{esc(text)}</span>'


def status_kind(status) -> str:
    s = str(status or "").lower()
    if s in ("published", "succeeded", "passed", "ok", "accepted", "current"):
        return "ok"
    if s in ("rejected", "failed", "refused", "error", "flagged"):
        return "bad"
    if s in ("rolled_back", "rolled back", "running", "superseded", "warning"):
        return "warn"
    return ""


def table(headers, rows, *, numeric=(), row_classes=None, cls: str = "") -> str:
    """An HTML table. ``rows`` hold already-escaped cell HTML (use :func:`esc`);
    ``numeric`` names header indices to right-align; ``row_classes`` one class per row."""
    numeric = set(numeric)
    out = [f'<table class="{esc(cls)}"><thead><tr>']
    for i, h in enumerate(headers):
        out.append(f'<th class="{"num" if i in numeric else ""}">{h}</th>')
    out.append("</tr></thead><tbody>")
    for r, row in enumerate(rows):
        klass = row_classes[r] if row_classes else ""
        out.append(f'<tr class="{esc(klass)}">')
        for i, cell in enumerate(row):
            out.append(f'<td class="{"num" if i in numeric else ""}">{cell}</td>')
        out.append("</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def kv_table(pairs) -> str:
    """A two-column key/value table without a header; keys and values are escaped here."""
    rows = "".join(f"<tr><td>{esc(k)}</td><td>{esc(v)}</td></tr>" for k, v in pairs)
    return f'<table class="kv"><tbody>{rows}</tbody></table>'


def img_data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def figure_html(name: str, png: bytes, caption: str, title: str) -> str:
    """A <figure> with the PNG inline; ``caption`` is HTML already escaped, ``title`` plain text."""
    return (f'<figure id="fig-{esc(name)}"><img src="{img_data_uri(png)}" alt="{esc(title)}" '
            f'data-figure="{esc(name)}"><figcaption><b>{esc(title)}.</b> {caption}</figcaption></figure>')


def figure_renderer(figs):
    """A function name → <figure> HTML ("" for a figure that was not made), over a list of
    ``(name, title, png, caption)``."""
    by_name = {name: (title, png, cap) for name, title, png, cap in figs}

    def render(name: str) -> str:
        if name not in by_name:
            return ""
        title, png, cap = by_name[name]
        return figure_html(name, png, cap, title)

    return render


def page(title: str, body: str, *, generated_at=None) -> str:
    """The whole self-contained page."""
    gen = fmt_time(generated_at or utc_now())
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"><title>{esc(title)}</title>"
            f"<style>{CSS}</style></head><body>{body}"
            f"<footer>Generated by magcal reports at {esc(gen)}. Self-contained page: figures are embedded, "
            "nothing is fetched from the network.</footer>"
            f"{IMAGE_CHECK_SCRIPT}</body></html>\n")
