"""report.html: the session's report.md as one self-contained HTML page (its figures
embedded as data URIs), for a reader without a Markdown viewer or the session folder.

Order of calls: `lab.report.write_report` writes report.md and its figures, then
`write_html(session_dir, markdown_text, title=...)`. It converts; it adds no content.
"""
from __future__ import annotations

import base64
import html
import os
import re

import markdown

from virtual_bench.core.atomic import write_text_atomic

STYLE = ("body{font-family:sans-serif;max-width:70em;margin:2em auto;padding:0 1em;"
         "line-height:1.4}table{border-collapse:collapse;font-size:85%;margin:1em 0}"
         "td,th{border:1px solid #bbb;padding:2px 6px;text-align:right}"
         "th{background:#eee}img{max-width:100%}code{background:#f4f4f4}")


def _embed(session_dir: str, body: str) -> str:
    """Every <img src="figures/NAME.png"> replaced by the file's data URI (left as it is
    when the file is missing)."""
    def data_uri(m: re.Match) -> str:
        path = os.path.join(session_dir, html.unescape(m.group(2)))
        try:
            with open(path, "rb") as f:
                b64 = base64.b64encode(f.read()).decode("ascii")
        except OSError:
            return m.group(0)
        return f'{m.group(1)}data:image/png;base64,{b64}"'
    return re.sub(r'(<img[^>]*\bsrc=")(figures/[^"]+\.png)"', data_uri, body)


def write_html(session_dir: str, markdown_text: str, *, title: str) -> str:
    """report.html in session_dir from markdown_text; returns its path."""
    body = markdown.markdown(markdown_text, extensions=["tables"], output_format="html")
    page = (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{STYLE}</style></head>\n<body>\n"
            f"{_embed(session_dir, body)}\n</body></html>\n")
    path = os.path.join(session_dir, "report.html")
    write_text_atomic(path, page)
    return path
