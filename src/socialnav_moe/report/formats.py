"""A table as Markdown, CSV, LaTeX (booktabs, as the paper) and HTML; each file written atomically.

Two shapes: a results :class:`~socialnav_moe.report.tables.Table` (paired paper/ours columns,
bold bests) and a plain :class:`Grid` of strings (the claims table).
"""

from __future__ import annotations

import csv
import dataclasses
import html
import io
from pathlib import Path

from socialnav_moe.io import atomic_path
from socialnav_moe.report.stats import Summary, format_value
from socialnav_moe.report.tables import Column, Row, Table

NONE = {"md": "—", "html": "—", "tex": "--"}
PM = {"md": "±", "html": "±", "tex": r"$\pm$"}
BOLD = {"md": "**{}**", "html": "<b>{}</b>", "tex": r"\textbf{{{}}}"}
_TEX_ESCAPES = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
                "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\^{}",
                "±": r"$\pm$", "—": "--", "`": ""}


def tex_escape(text: str) -> str:
    return "".join(_TEX_ESCAPES.get(ch, ch) for ch in str(text))


def _esc(text: str, style: str) -> str:
    if style == "tex":
        return tex_escape(text)
    if style == "html":
        return html.escape(str(text))
    return str(text).replace("|", "\\|")


def cell_text(value: float | Summary | None, fmt: str, style: str, n_seeds: int = 1,
              seeded: bool = True) -> str:
    """``0.523``, ``0.523 ± 0.012`` or ``0.523 (CI n/a)``; a dash when there is no value.

    A summary of fewer seeds than the profile's ``n_seeds`` says how many it has
    (``0.523 ± 0.040 (n=2)``, ``0.523 (n=1)``); a quantity that cannot vary between seeds
    (``seeded=False``) shows its mean alone.
    """
    if value is None:
        return NONE[style]
    if not isinstance(value, Summary):
        return format_value(value, fmt)
    mean = format_value(value.mean, fmt)
    if not seeded:
        return mean
    if value.n < n_seeds:
        spread = f" {PM[style]} {format_value(value.half, fmt)}" if value.has_ci else ""
        return f"{mean}{spread} (n={value.n})"
    return f"{mean} {PM[style]} {format_value(value.half, fmt)}" if value.has_ci else f"{mean} (CI n/a)"


def _cell(table: Table, i: int, row: Row, col: Column, style: str) -> str:
    text = cell_text(row.value(col), col.metric.fmt, style, table.n_seeds, col.metric.seeded)
    return BOLD[style].format(text) if (i, col.id) in table.bold else text


def _flat_header(col: Column) -> str:
    return f"{col.metric.title} ({col.source})" if col.metric.paper_key else col.metric.title


def to_markdown(table: Table) -> str:
    headers = [lab.header for lab in table.spec.labels] + [_flat_header(c) for c in table.columns]
    lines = [f"### {table.caption.split(':', 1)[0]}", "", table.caption, "",
             "| " + " | ".join(_esc(h, "md") for h in headers) + " |",
             "|" + "|".join(":---" if i < len(table.spec.labels) else "---:" for i in range(len(headers))) + "|"]
    for i, row in enumerate(table.rows):
        cells = [_esc(x, "md") for x in row.labels] + [_cell(table, i, row, c, "md") for c in table.columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def to_csv(table: Table) -> str:
    """Machine-readable: unrounded paper value, ours mean, CI bounds and seed count."""
    header = [lab.header for lab in table.spec.labels]
    for c in table.columns:
        k = c.metric.key
        header += [f"{k}_paper"] if c.source == "paper" else [f"{k}_mean", f"{k}_ci_low", f"{k}_ci_high", f"{k}_n"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in table.rows:
        out = list(row.labels)
        for c in table.columns:
            v = row.value(c)
            if c.source == "paper":
                out.append("" if v is None else repr(float(v)))
            elif v is None:
                out += ["", "", "", ""]
            else:
                out += [repr(v.mean), "" if v.lo is None else repr(v.lo), "" if v.hi is None else repr(v.hi), v.n]
        w.writerow(out)
    return buf.getvalue()


def _groups(table: Table) -> list[tuple[Column, int]]:
    """Header groups: (first column, width 2 for a paper/ours pair, else 1)."""
    groups, cols = [], table.columns
    i = 0
    while i < len(cols):
        pair = cols[i].source == "paper" and i + 1 < len(cols) and cols[i + 1].metric == cols[i].metric
        groups.append((cols[i], 2 if pair else 1))
        i += 2 if pair else 1
    return groups


def to_latex(table: Table) -> str:
    n_lab = len(table.spec.labels)
    top, rules, second = [""] * n_lab, [], [tex_escape(lab.header) for lab in table.spec.labels]
    pos = n_lab + 1
    for col, width in _groups(table):
        if width == 2:
            top.append(rf"\multicolumn{{2}}{{c}}{{{tex_escape(col.metric.title)}}}")
            rules.append(rf"\cmidrule(lr){{{pos}-{pos + 1}}}")
            second += ["paper", "ours"]
        else:
            top.append("")
            second.append(tex_escape(col.metric.title))
        pos += width
    body = [" & ".join([tex_escape(x) for x in row.labels]
                       + [_cell(table, i, row, c, "tex") for c in table.columns]) + r" \\"
            for i, row in enumerate(table.rows)]
    key = table.spec.key
    return "\n".join([
        rf"% {key}: needs \usepackage{{booktabs,graphicx}}",
        r"\begin{table*}[t]", r"\centering",
        rf"\caption{{{tex_escape(table.caption)}}}", rf"\label{{tab:repro-{key.replace('_', '-')}}}",
        r"\resizebox{\textwidth}{!}{%",
        rf"\begin{{tabular}}{{{'l' * n_lab}{'c' * len(table.columns)}}}", r"\toprule",
        " & ".join(top) + r" \\", " ".join(rules), " & ".join(second) + r" \\", r"\midrule",
        *body, r"\bottomrule", r"\end{tabular}}", r"\end{table*}", ""])


def to_html(table: Table) -> str:
    th = []
    for lab in table.spec.labels:
        th.append(f'<th rowspan="2">{html.escape(lab.header)}</th>')
    sub = []
    for col, width in _groups(table):
        if width == 2:
            th.append(f'<th colspan="2">{html.escape(col.metric.title)}</th>')
            sub += ["<th>paper</th>", "<th>ours</th>"]
        else:
            th.append(f'<th rowspan="2">{html.escape(col.metric.title)}</th>')
    rows = []
    for i, row in enumerate(table.rows):
        cells = [f"<td class=\"label\">{html.escape(x)}</td>" for x in row.labels]
        cells += [f'<td class="{c.source}">{_cell(table, i, row, c, "html")}</td>' for c in table.columns]
        rows.append("<tr>" + "".join(cells) + "</tr>")
    return (f'<table class="results" id="{table.spec.key}"><caption>{html.escape(table.caption)}</caption>'
            f"<thead><tr>{''.join(th)}</tr><tr>{''.join(sub)}</tr></thead>"
            f"<tbody>{''.join(rows)}</tbody></table>")


@dataclasses.dataclass
class Grid:
    """A plain table of strings (e.g. the claims)."""

    key: str
    caption: str
    headers: list[str]
    rows: list[list[str]]
    widths: tuple[float, ...] = ()  # LaTeX column widths, fractions of \textwidth

    def markdown(self) -> str:
        lines = [f"### {self.key}", "", self.caption, "", "| " + " | ".join(self.headers) + " |",
                 "|" + "---|" * len(self.headers)]
        lines += ["| " + " | ".join(_esc(c, "md") for c in r) + " |" for r in self.rows]
        return "\n".join(lines) + "\n"

    def csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.headers)
        w.writerows(self.rows)
        return buf.getvalue()

    def latex(self) -> str:
        widths = self.widths or (0.95 / len(self.headers),) * len(self.headers)
        spec = "".join(f"p{{{w:.2f}\\textwidth}}" for w in widths)
        body = [" & ".join(tex_escape(c) for c in r) + r" \\" for r in self.rows]
        return "\n".join([rf"% {self.key}: needs \usepackage{{booktabs}}", r"\begin{table*}[t]", r"\centering",
                          rf"\caption{{{tex_escape(self.caption)}}}", rf"\label{{tab:repro-{self.key}}}",
                          r"\footnotesize", rf"\begin{{tabular}}{{{spec}}}", r"\toprule",
                          " & ".join(tex_escape(h) for h in self.headers) + r" \\", r"\midrule",
                          *body, r"\bottomrule", r"\end{tabular}", r"\end{table*}", ""])

    def html(self, classes: dict[int, callable] | None = None) -> str:
        head = "".join(f"<th>{html.escape(h)}</th>" for h in self.headers)
        body = []
        for r in self.rows:
            tds = []
            for j, c in enumerate(r):
                cls = (classes or {}).get(j)
                attr = f' class="{cls(c)}"' if cls else ""
                tds.append(f"<td{attr}>{html.escape(c)}</td>")
            body.append("<tr>" + "".join(tds) + "</tr>")
        return (f'<table class="grid" id="{self.key}"><caption>{html.escape(self.caption)}</caption>'
                f"<thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>")


def _write(path: Path, text: str) -> Path:
    """Atomic; a file that already holds ``text`` is left alone (its mtime too), so that a table
    written by a per-table job is not touched when the whole report rebuilds it."""
    path = Path(path)
    if path.is_file() and path.read_text(encoding="utf-8") == text:
        return path
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path


def write_table(table: Table | Grid, folder: Path) -> list[Path]:
    """``<key>.md``, ``<key>.csv`` and ``<key>.tex`` in ``folder``."""
    key = table.spec.key if isinstance(table, Table) else table.key
    if isinstance(table, Table):
        texts = {"md": to_markdown(table), "csv": to_csv(table), "tex": to_latex(table)}
    else:
        texts = {"md": table.markdown(), "csv": table.csv(), "tex": table.latex()}
    return [_write(Path(folder) / f"{key}.{ext}", text) for ext, text in texts.items()]
