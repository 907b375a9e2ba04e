"""report.html: report.md as one self-contained page; plant text is shown as text (the pages
the verbs write are tested in tests/test_schemas.py, beside the other verb outputs)."""

import base64
from html.parser import HTMLParser

import pytest

from test_security import HOSTILE
from ude_design.report.html import report_html

#: The tags and attributes the page is made of; anything else came from the input.
TAGS = {"html", "head", "meta", "title", "style", "body", "h1", "h2", "h3", "h4", "h5", "h6",
        "p", "ul", "li", "table", "tr", "th", "td", "strong", "code", "figure", "img",
        "figcaption"}
ATTRS = {("html", "lang"), ("meta", "charset"), ("img", "alt"), ("img", "src")}
PNG = b"\x89PNG\r\n\x1a\n" + b"\0" * 16


class Page(HTMLParser):
    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.tags, self.attrs, self.text, self.srcs = [], set(), [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        for k, v in attrs:
            self.attrs.add((tag, k))
            if k == "src":
                self.srcs.append(v)

    def handle_data(self, data):
        self.text.append(data)


def parse(page: str) -> Page:
    p = Page()
    p.feed(page)
    p.close()
    return p


@pytest.mark.parametrize("label", HOSTILE[:60] + HOSTILE[-12:])
def test_a_hostile_label_stays_text_wherever_the_report_quotes_it(label, tmp_path):
    md = "\n".join([f"# {label}", "", label, "", f"- case {label}", "",
                    "| set | value |", "|---|---|", f"| {label} | **{label}** |", "",
                    f"![{label}](fig.png)", "", f"`{label}`"])
    (tmp_path / "fig.png").write_bytes(PNG)
    page = report_html(md, tmp_path, label)
    p = parse(page)
    assert set(p.tags) <= TAGS, set(p.tags) - TAGS
    assert p.attrs <= ATTRS, p.attrs - ATTRS
    assert all(s.startswith("data:image/png;base64,") for s in p.srcs)
    assert p.tags.count("script") == 0 and "<script" not in page
    simple = label.strip() and not set(label) & set("`*|\0\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029")
    if simple:               # no Markdown or line break in it: shown as written
        assert p.text.count(label.strip()) >= 4


def test_only_the_folders_own_figures_are_embedded(tmp_path):
    (tmp_path / "a.png").write_bytes(PNG)
    (tmp_path / "b.svg").write_text("<svg xmlns='http://www.w3.org/2000/svg'/>")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "c.png").write_bytes(PNG)
    (tmp_path.parent / "outside.png").write_bytes(PNG)
    (tmp_path / "notes.txt").write_text("secret")
    (tmp_path / "link.png").symlink_to(tmp_path.parent / "outside.png")
    md = "\n".join(f"![{n}]({n})" for n in ("a.png", "b.svg", "sub/c.png", "../outside.png",
                                             "notes.txt", "missing.png", "link.png"))
    p = parse(report_html(md, tmp_path, "t"))
    assert p.srcs == ["data:image/png;base64," + base64.b64encode(PNG).decode(),
                      "data:image/svg+xml;base64," + base64.b64encode(
                          (tmp_path / "b.svg").read_bytes()).decode()]
    text = "".join(p.text)
    for n in ("sub/c.png", "../outside.png", "notes.txt", "missing.png", "link.png"):
        assert f"[figure {n}: {n}]" in text
    assert "secret" not in text


def test_tables_lists_and_headings_keep_their_structure(tmp_path):
    md = ("# Title\n\nSome **bold** and `code`.\n\n- one\n  continued\n- two\n\n"
          "| a | b |\n|---|---|\n| 1 | 2 |\n| 3 | 4 |\n\n## Next\n")
    page = report_html(md, tmp_path, "T")
    assert "<h1>Title</h1>" in page and "<h2>Next</h2>" in page
    assert "<p>Some <strong>bold</strong> and <code>code</code>.</p>" in page
    assert "<li>one continued</li>" in page and "<li>two</li>" in page
    assert page.count("<tr>") == 3 and "<th>a</th><th>b</th>" in page and "<td>4</td>" in page
