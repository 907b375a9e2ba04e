"""Free text from a plant file, made inert before it reaches C, Make, CMake or a figure.

A plant file is untrusted input (docs/security.md). Names are identifiers
(``[a-z][a-z0-9_]*`` for the library, SymPy-compatible names for symbols), so the
only free text a plant file or an option can carry is a *label*: a description,
a unit, a case title, a legend label. Labels are handled in two steps, each in one
function of this module:

1. **On entry** (:func:`check_label`, called where the plant, its scenario cases
   and the options are read): a label is a string of at most
   :data:`MAX_LABEL` printable characters. A control character (newline, CR, NUL,
   TAB), a format character (the bidi controls U+202A..U+202E, U+2066..U+2069,
   zero-width joiners), a line or paragraph separator (U+2028, U+2029), any other
   space than U+0020, a surrogate or a private-use or unassigned code point is
   refused with a :class:`~ude_design.errors.PlantError` naming the field and the
   character (``U+2028``).

2. **On the way out**, whatever the label holds:

   - :func:`c_text` for every comment of the generated C and header files and of
     the Makefile and CMake fragments. Its result is printable ASCII without a
     backslash, without ``??`` (so no trigraph), without ``/*``, ``*/`` or ``//``
     and without ``@``: it cannot end a comment, splice a line (a backslash, or the
     trigraph ``??/`` that becomes one), open a nested comment, or touch the
     ``@HASH@`` placeholder. Every character outside printable ASCII, and the
     backslash, is written ``<U+XXXX>``, except a few unit symbols with a plain
     ASCII spelling (``µ`` -> ``u``, ``°`` -> ``deg``, ``Ω`` -> ``Ohm``, ``²`` ->
     ``^2``, ``³`` -> ``^3``, ``·`` -> ``*``).
   - Figures are drawn with matplotlib's ``text.parse_math`` off
     (:data:`ude_design.report.style.INERT_TEXT`), so a ``$`` in a label is a
     dollar sign and mathtext never parses a user's text.

:func:`check_c_file` is a last gate applied to every generated C-side file: no
byte outside printable ASCII (newline apart), no backslash-newline, no carriage
return and no trigraph. It cannot make text inert (that is :func:`c_text`'s job);
it refuses a file in which something escaped both.
"""

from __future__ import annotations

import re
import unicodedata

from .errors import CodegenError, PlantError

__all__ = ["MAX_LABEL", "check_label", "c_text", "check_c_file"]

#: The longest label accepted (characters).
MAX_LABEL = 200

_ASCII_FOR = {"\u00b5": "u", "\u03bc": "u", "\u00b0": "deg", "\u2126": "Ohm", "\u03a9": "Ohm",
              "\u00b2": "^2", "\u00b3": "^3", "\u00b7": "*", "\u00d7": "x"}


def _refused_char(ch: str) -> bool:
    cat = unicodedata.category(ch)
    if ch == " ":
        return False
    return cat[0] in "CZ"          # Cc Cf Cs Co Cn, Zs (other spaces), Zl, Zp


def check_label(value, field: str, *, error: type = PlantError, multiline: bool = False,
                max_len: int = MAX_LABEL) -> str:
    """``value`` if it is an acceptable label, else ``error`` naming ``field``.

    Parameters
    ----------
    value : str
        A description, unit, title or legend label.
    field : str
        Where it was written, for the message (``"plant.units entry 'u'"``).
    error : type, default PlantError
        The exception raised (a :class:`~ude_design.errors.UdeDesignError`).
    multiline : bool, default False
        Accept newlines (the plant file's top-level ``description``, which reaches
        report.md only, never C).
    max_len : int, default MAX_LABEL
        The longest text accepted.

    Raises
    ------
    error
        ``value`` is not a string, too long, or holds a character that is refused.
    """
    if not isinstance(value, str):
        raise error(f"{field} must be a string, got {type(value).__name__} {value!r:.60}")
    if len(value) > max_len:
        raise error(f"{field} is {len(value)} characters long; it holds at most {max_len}")
    for pos, ch in enumerate(value):
        if _refused_char(ch) and not (multiline and ch == "\n"):
            name = unicodedata.name(ch, "a control character")
            raise error(f"{field} holds U+{ord(ch):04X} ({name.lower()}) at character "
                             f"{pos + 1}; a label is printable text on one line (letters, digits, "
                             "punctuation, symbols and plain spaces)")
    return value


def c_text(text: str) -> str:
    """``text`` as it may stand inside a C comment or a Make/CMake comment (see the module)."""
    out = []
    for ch in str(text):
        if ch in _ASCII_FOR:
            out.append(_ASCII_FOR[ch])
        elif " " <= ch <= "~" and ch not in "\\@":
            out.append(ch)
        else:
            out.append(f"<U+{ord(ch):04X}>")
    s = "".join(out)
    # Break the pairs one by one until none is left ("???" and "*/*" need more than one pass).
    prev = None
    while prev != s:
        prev = s
        s = s.replace("??", "? ?").replace("*/", "* /").replace("/*", "/ *").replace("//", "/ /")
    return s


_TRIGRAPH = re.compile(r"\?\?[=(/)'<!>\-]")


def check_c_file(fname: str, text: str) -> str:
    """``text`` unchanged, or a :class:`CodegenError` if the file is not plain, splice-free ASCII."""
    for lineno, line in enumerate(text.split("\n"), 1):
        bad = next((ch for ch in line if not (" " <= ch <= "~")), None)
        if bad is not None:
            raise CodegenError(f"{fname} line {lineno}: holds U+{ord(bad):04X}; generated C is "
                               "printable ASCII (a label that reached it unescaped)")
        if line.endswith("\\") and not fname.endswith((".mk", ".cmake", ".txt")):
            raise CodegenError(f"{fname} line {lineno}: ends in a line splice")
        if _TRIGRAPH.search(line):
            raise CodegenError(f"{fname} line {lineno}: holds a trigraph")
    return text
