"""A self-contained HTML page: inline CSS, PNG images as base64 data URIs, no external resources.

The page carries a tiny inline script that, once loaded, counts the images that decoded
(``naturalWidth > 0``) and writes the counts into the data attributes of the hidden
``<div id="render-check">``, so a headless browser test can read them from the dumped DOM (the reader
sees nothing of it). Text written ``**so**`` is set in bold, in paragraphs as in table cells.
"""

from __future__ import annotations

import base64
import html
import re
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Iterator, Sequence

CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:24px auto;max-width:1200px;
color:#222;line-height:1.4;padding:0 16px}
h1{font-size:1.6em}h2{font-size:1.25em;border-bottom:1px solid #ddd;padding-bottom:4px;margin-top:2em}
h3{font-size:1.05em}
table{border-collapse:collapse;margin:8px 0 16px;font-size:0.85em;display:block;overflow-x:auto;max-width:100%}
th,td{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}td{white-space:nowrap}
table.info td{white-space:normal}
figure{margin:12px 0}img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:0.85em;color:#555}
.note{color:#555;font-size:0.9em}code{background:#f4f4f4;padding:0 3px}
.lead{font-size:1.05em;background:#f4f8fb;border-left:4px solid #0072B2;padding:8px 12px}
.sub{color:#555;margin-top:-0.6em}
details{margin:8px 0}summary{cursor:pointer;color:#0072B2}
nav{font-size:0.9em;line-height:1.8}nav a{margin-right:14px;white-space:nowrap}
table.info td{text-align:left}
caption{caption-side:top;text-align:left;font-size:0.95em;color:#333;padding-bottom:2px}
"""

CHECK_JS = """
window.addEventListener('load', function () {
  var imgs = document.images, ok = 0;
  for (var i = 0; i < imgs.length; i++) { if (imgs[i].complete && imgs[i].naturalWidth > 0) ok++; }
  var d = document.getElementById('render-check');
  d.setAttribute('data-images', String(imgs.length));
  d.setAttribute('data-rendered', String(ok));
  d.setAttribute('data-tables', String(document.getElementsByTagName('table').length));
});
"""


def esc(text: object) -> str:
    return html.escape(str(text), quote=True)


def data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def marked(text: object) -> str:
    """Escaped text with ``**…**`` set in bold."""
    return re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", esc(str(text)))


def table_html(header: Sequence[str] | None, rows: Sequence[Sequence[object]], caption: str | None = None,
               cls: str | None = None) -> str:
    """An HTML table; text wrapped in ``**…**`` is set in bold (the significantly best values), also
    inside a cell such as ``**1.23** ± 0.05``."""
    def cell(v: object, tag: str) -> str:
        return f"<{tag}>{marked(v)}</{tag}>"

    parts = [f'<table class="{cls}">' if cls else "<table>"]
    if caption:
        parts.append(f"<caption>{marked(caption)}</caption>")
    if header:
        parts.append("<tr>" + "".join(cell(h, "th") for h in header) + "</tr>")
    for row in rows:
        parts.append("<tr>" + "".join(cell(v, "td") for v in row) + "</tr>")
    parts.append("</table>")
    return "\n".join(parts)


def markdown_tables(text: str) -> list[tuple[list[str], list[list[str]]]]:
    """The pipe tables of a Markdown text as (header, rows)."""
    tables: list[tuple[list[str], list[list[str]]]] = []
    block: list[str] = []
    for line in text.splitlines() + [""]:
        if line.strip().startswith("|"):
            block.append(line.strip())
            continue
        if len(block) >= 2 and re.fullmatch(r"\|[\s:|-]+\|?", block[1]):
            split = [[c.strip() for c in b.strip("|").split("|")] for b in block]
            tables.append((split[0], split[2:]))
        block = []
    return tables


@dataclass
class Page:
    """Sections in order; ``render`` gives the whole HTML document, with a line of links to the
    top-level sections under the title."""

    title: str
    subtitle: str = ""
    lead: list[str] = field(default_factory=list)  # the first lines, above the links
    parts: list[str] = field(default_factory=list)
    sections: list[tuple[str, str]] = field(default_factory=list)  # (anchor, heading) of every h2

    def heading(self, text: str, level: int = 2) -> None:
        anchor = re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")
        if level == 2:
            self.sections.append((anchor, text))
        self.parts.append(f'<h{level} id="{anchor}">{esc(text)}</h{level}>')

    def paragraph(self, text: str, cls: str | None = None) -> None:
        attr = f' class="{cls}"' if cls else ""
        self.parts.append(f"<p{attr}>{marked(text)}</p>")

    def items(self, lines: Sequence[str], cls: str | None = None) -> None:
        """A bulleted list."""
        attr = f' class="{cls}"' if cls else ""
        self.parts.append(f"<ul{attr}>" + "".join(f"<li>{marked(line)}</li>" for line in lines) + "</ul>")

    def code(self, text: str) -> None:
        self.parts.append(f"<pre><code>{esc(text)}</code></pre>")

    def table(self, header: Sequence[str] | None, rows: Sequence[Sequence[object]], caption: str | None = None,
              cls: str | None = None) -> None:
        """A table; ``header`` None: rows only (a key / value list)."""
        self.parts.append(table_html(header, rows, caption, cls))

    def image(self, png: bytes, caption: str, alt: str | None = None) -> None:
        self.parts.append(f'<figure><img src="{data_uri(png)}" alt="{esc(alt or caption)}">'
                          f"<figcaption>{marked(caption)}</figcaption></figure>")

    @contextmanager
    def details(self, summary: str, open_: bool = False) -> Iterator[None]:
        """What is added inside the block is folded away under ``summary`` (opened by a click)."""
        self.parts.append(f"<details{' open' if open_ else ''}><summary>{marked(summary)}</summary>")
        try:
            yield
        finally:
            self.parts.append("</details>")

    def render(self) -> str:
        body = "\n".join(self.parts)
        nav = ("<nav>" + " ".join(f'<a href="#{a}">{esc(t)}</a>' for a, t in self.sections) + "</nav>\n"
               if len(self.sections) > 2 else "")
        sub = f'<p class="sub">{marked(self.subtitle)}</p>\n' if self.subtitle else ""
        sub += "".join(f'<p class="lead">{marked(line)}</p>\n' for line in self.lead[:1])
        sub += "".join(f"<p>{marked(line)}</p>\n" for line in self.lead[1:])
        return (
            "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"><title>{esc(self.title)}</title>"
            f"<style>{CSS}</style></head>\n<body>\n<h1>{esc(self.title)}</h1>\n{sub}{nav}"
            '<div id="render-check" hidden data-images="-1" data-rendered="-1"></div>\n'
            f"{body}\n<script>{CHECK_JS}</script>\n</body></html>\n"
        )
