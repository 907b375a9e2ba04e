"""``report.html``: the report of a folder as one self-contained page.

:func:`report_html` turns the ``report.md`` a verb wrote into HTML, with every figure
it shows embedded (``data:`` URIs: PNG, or SVG as an image, so that no script in a
figure runs), one style sheet inline and nothing fetched: the page reads offline and
can be mailed as one file. It reads the subset of Markdown the reports use: headings,
paragraphs, ``-`` lists, pipe tables, ``**bold**``, ```code```, and image lines
``![alt](file)``.

Plant files are untrusted (``docs/security.md``), and the report quotes them (names,
descriptions, labels, expressions): every piece of text goes through
:func:`html.escape` before any markup is added, so a label such as
``<script>`` or ``" onload="`` is shown as text. A figure is embedded only when it is
a file of the report's own folder with a figure suffix (no path, no ``..``); any other
image reference stays as its escaped alt text.
"""

from __future__ import annotations

import base64
import html
import re
from pathlib import Path

__all__ = ["report_html", "write_report_html"]

_MIME = {".png": "image/png", ".svg": "image/svg+xml"}
_IMAGE = re.compile(r"^!\[([^\]]*)\]\(([^)\s]+)\)$")
_STYLE = """
body { font-family: sans-serif; max-width: 62rem; margin: 2rem auto; padding: 0 1rem;
       line-height: 1.45; color: #222; }
table { border-collapse: collapse; margin: 0.8rem 0; font-size: 0.92rem; }
th, td { border: 1px solid #bbb; padding: 0.25rem 0.5rem; text-align: left;
         vertical-align: top; }
th { background: #eee; }
code { background: #f3f3f3; padding: 0 0.2rem; }
figure { margin: 1rem 0; }
figure img { max-width: 100%; height: auto; }
figcaption { font-size: 0.85rem; color: #555; }
"""


def _inline(text: str) -> str:
    """One line of Markdown text as HTML: escaped first, then code and bold spans."""
    out = []
    for k, part in enumerate(text.split("`")):
        e = html.escape(part, quote=True)
        if k % 2:
            out.append(f"<code>{e}</code>")
        else:
            out.append(re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", e))
    if text.count("`") % 2:          # an unpaired backtick: as written
        return html.escape(text, quote=True)
    return "".join(out)


def _cells(line: str) -> list[str]:
    body = line.strip()
    if body.startswith("|"):
        body = body[1:]
    if body.endswith("|"):
        body = body[:-1]
    return [c.strip() for c in body.split("|")]


def _figure(alt: str, target: str, folder: Path) -> str:
    name = Path(target)
    path = folder / target
    ok = (name.name == target and name.suffix.lower() in _MIME and path.is_file()
          and not path.is_symlink())
    if not ok:
        return f"<p>[figure {html.escape(alt, quote=True)}: {html.escape(target, quote=True)}]</p>"
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    a = html.escape(alt, quote=True)
    return (f'<figure><img alt="{a}" src="data:{_MIME[name.suffix.lower()]};base64,{data}">'
            f"<figcaption>{html.escape(target, quote=True)}</figcaption></figure>")


def report_html(markdown: str, folder: Path, title: str) -> str:
    """The page of ``markdown`` (a ``report.md``), its figures read from ``folder``."""
    body: list[str] = []
    lines = markdown.splitlines()
    para: list[str] = []
    items: list[str] = []

    def flush():
        if para:
            body.append("<p>" + " ".join(_inline(p) for p in para) + "</p>")
            para.clear()
        if items:
            body.append("<ul>\n" + "\n".join(f"<li>{_inline(i)}</li>" for i in items) + "\n</ul>")
            items.clear()

    i = 0
    while i < len(lines):
        line = lines[i].rstrip()
        m = re.match(r"^(#{1,6}) (.*)$", line)
        img = _IMAGE.match(line.strip())
        if not line.strip():
            flush()
        elif m:
            flush()
            k = len(m.group(1))
            body.append(f"<h{k}>{_inline(m.group(2))}</h{k}>")
        elif img:
            flush()
            body.append(_figure(img.group(1), img.group(2), folder))
        elif line.startswith("- "):
            if para:
                flush()
            items.append(line[2:])
        elif line.startswith("  ") and items:
            items[-1] += " " + line.strip()
        elif line.lstrip().startswith("|") and i + 1 < len(lines) \
                and re.fullmatch(r"\s*\|?[\s:|-]+\|?\s*", lines[i + 1]) and "-" in lines[i + 1]:
            flush()
            head = _cells(line)
            rows = []
            i += 2
            while i < len(lines) and lines[i].lstrip().startswith("|"):
                rows.append(_cells(lines[i]))
                i += 1
            out = ["<table>", "<tr>" + "".join(f"<th>{_inline(c)}</th>" for c in head) + "</tr>"]
            out += ["<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in rows]
            body.append("\n".join(out + ["</table>"]))
            continue
        else:
            if items:
                flush()
            para.append(line.strip())
        i += 1
    flush()
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{html.escape(title, quote=True)}</title>\n"
            f"<style>{_STYLE}</style>\n</head>\n<body>\n" + "\n".join(body) + "\n</body>\n</html>\n")


def write_report_html(folder: Path, title: str) -> Path:
    """Write ``folder/report.html`` from ``folder/report.md``; returns its path."""
    folder = Path(folder)
    page = report_html((folder / "report.md").read_text(encoding="utf-8"), folder, title)
    out = folder / "report.html"
    out.write_text(page, encoding="utf-8")
    return out
