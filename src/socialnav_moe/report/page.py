"""``reports/<profile>/index.html``: one self-contained page (inline CSS, images by relative
path) with the claims, every table, every figure, the profile, git commit and date."""

from __future__ import annotations

import dataclasses
import html
import re
from pathlib import Path
from typing import Mapping, Sequence

from socialnav_moe.io import atomic_path
from socialnav_moe.report.formats import Grid, to_html
from socialnav_moe.report.tables import Table

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",sans-serif;margin:2em auto;max-width:1400px;
     padding:0 1em;color:#1b1b1b;background:#fff;line-height:1.4}
h1{border-bottom:3px solid #1f5fd6;padding-bottom:.2em} h2{margin-top:2em;color:#1f3f86}
.meta{background:#f2f5fb;border-left:4px solid #1f5fd6;padding:.6em 1em}
table{border-collapse:collapse;margin:1em 0;font-size:13px} caption{text-align:left;padding:.4em 0;
     font-size:13px;color:#333;caption-side:top}
th,td{border:1px solid #c9cfdb;padding:3px 7px} th{background:#e8edf7}
td.paper{color:#555;background:#fafafa} td.label,td.paper,td.ours{white-space:nowrap}
td.agrees{background:#d8f3dc;font-weight:bold} td.disagrees{background:#fbd5d5;font-weight:bold}
td.inconclusive{background:#fff3c4;font-weight:bold}
.scroll{overflow-x:auto} figure{margin:1.2em 0} figure img{max-width:100%;border:1px solid #ddd}
figcaption{font-size:13px;color:#333} .files a{margin-right:.8em;font-size:12px}
"""


@dataclasses.dataclass
class Figure:
    path: str      # relative to the page
    caption: str


def markdown_to_html(text: str) -> str:
    """The subset of Markdown the dataset report writes: headings, pipe tables, paragraphs."""
    out, table = [], []

    def flush():
        if table:
            rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in table]
            rows = [r for r in rows if not all(re.fullmatch(r":?-+:?", c) for c in r)]
            head = "".join(f"<th>{html.escape(c)}</th>" for c in rows[0])
            body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows[1:])
            out.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
            table.clear()

    for line in text.splitlines():
        if line.lstrip().startswith("|"):
            table.append(line)
            continue
        flush()
        m = re.match(r"(#+)\s+(.*)", line)
        if m:
            level = min(6, len(m.group(1)) + 2)
            out.append(f"<h{level}>{html.escape(m.group(2))}</h{level}>")
        elif line.strip():
            out.append(f"<p>{html.escape(line)}</p>")
    flush()
    return "\n".join(out)


def _files(key: str) -> str:
    links = "".join(f'<a href="tables/{key}.{ext}">{key}.{ext}</a>' for ext in ("md", "csv", "tex"))
    return f'<div class="files">{links}</div>'


def _verdict_class(text: str) -> str:
    return text if text in ("agrees", "disagrees", "inconclusive") else ""


def render(profile: str, commit: str, date: str, seeds: Sequence[int], main_metric: str,
           claims: Grid | None, tables: Mapping[str, Table], figures: Sequence[Figure],
           dataset_figures: Sequence[Figure], dataset_table: str | None, notes: Sequence[str] = ()) -> str:
    parts = [f"<h1>SocialNav-MoE reproduction: profile <code>{html.escape(profile)}</code></h1>",
             '<div class="meta">'
             f"<b>profile</b> {html.escape(profile)} &middot; <b>seeds</b> {html.escape(', '.join(map(str, seeds)))}"
             f" &middot; <b>git commit</b> <code>{html.escape(commit)}</code> &middot; <b>date</b> {html.escape(date)}"
             f"<br>Main metric: <b>{html.escape(main_metric.upper())}</b> (the paper's headline metric). "
             "Reproduced cells: mean &plusmn; 95% Student-t interval over the seeds (CI n/a with one seed); "
             "paper cells: the numbers the paper reports, on its own data and models.</div>"]
    if notes:
        parts.append("<ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in notes) + "</ul>")
    if claims is not None:
        verdict_col = len(claims.headers) - 1
        parts += ["<h2>Claims</h2>", '<div class="scroll">', claims.html({verdict_col: _verdict_class}),
                  "</div>", _files("claims")]
    if tables:
        parts.append("<h2>Tables</h2>")
    for key, table in tables.items():
        parts += ['<div class="scroll">', to_html(table), "</div>", _files(key)]
    if figures:
        parts.append("<h2>Figures</h2>")
    for fig in figures:
        parts.append(f'<figure><img src="{html.escape(fig.path)}" alt="{html.escape(fig.caption)}">'
                     f"<figcaption>{html.escape(fig.caption)}</figcaption></figure>")
    parts.append("<h2>Dataset</h2>")
    for fig in dataset_figures:
        parts.append(f'<figure><img src="{html.escape(fig.path)}" alt="{html.escape(fig.caption)}">'
                     f"<figcaption>{html.escape(fig.caption)}</figcaption></figure>")
    if dataset_table is not None:
        parts += ['<div class="scroll">', markdown_to_html(dataset_table), "</div>"]
    body = "\n".join(parts)
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>SocialNav-MoE reproduction ({html.escape(profile)})</title><style>{CSS}</style></head>"
            f"<body>\n{body}\n</body></html>\n")


def write(path: Path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path


_REF = re.compile(r'(?:src|href)="([^"#:]+)"')


def referenced_files(page: str) -> list[str]:
    """Every relative ``src`` / ``href`` of a page (what must exist beside it)."""
    return list(dict.fromkeys(html.unescape(m) for m in _REF.findall(page)))
