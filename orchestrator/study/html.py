"""report.md as one self-contained HTML file: the Markdown rendered (markdown-it-py, with
tables), every image and every linked figure (PNG) embedded as a data URI, so the file
opens in a browser anywhere. Links to other files (tables, sound files) stay relative to
the report's folder."""

from __future__ import annotations

import base64
import html
import re
from pathlib import Path
from urllib.parse import unquote

from markdown_it import MarkdownIt

STYLE = """body { font-family: sans-serif; max-width: 72em; margin: 2em auto; line-height: 1.4; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.5em; vertical-align: top; }
img { max-width: 100%; }
figure { margin: 2em 0; }"""


def _png(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def write_html(markdown: Path) -> Path:
    """``report.html`` beside ``markdown`` (a report.md whose links are relative to its
    folder): images embedded where they stand; a link to a PNG leads to the figure,
    embedded in an appendix; other links unchanged."""
    folder = markdown.parent
    body = MarkdownIt("commonmark").enable("table").render(markdown.read_text(encoding="utf-8"))
    body = re.sub(r'<img src="([^"]+\.png)"',
                  lambda m: f'<img src="{_png(folder / _target(m.group(1)))}"', body)
    figures: dict[str, int] = {}

    def anchor(match: re.Match) -> str:
        target = _target(match.group(1))
        number = figures.setdefault(target, len(figures) + 1)
        return f'<a href="#figure-{number}"'

    body = re.sub(r'<a href="([^":]+\.png)"', anchor, body)
    appendix = "".join(
        f'<figure id="figure-{number}"><img src="{_png(folder / target)}" '
        f'alt="{html.escape(target)}"><figcaption>{html.escape(target)}</figcaption></figure>\n'
        for target, number in figures.items())
    title = re.search(r"<h1>(.*?)</h1>", body)
    page = (f"<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{title.group(1) if title else 'report'}</title>\n<style>\n{STYLE}\n"
            f"</style>\n</head>\n<body>\n{body}"
            + (f"<h2>Figures</h2>\n{appendix}" if appendix else "") + "</body>\n</html>\n")
    path = folder / "report.html"
    path.write_text(page, encoding="utf-8")
    return path


def _target(attribute: str) -> str:
    """A link's file name as written in the Markdown (markdown-it escapes and
    percent-encodes it in the HTML)."""
    return unquote(html.unescape(attribute))
