"""Every JSON document the tool prints or writes carries its "schema" and validates
against docs/schemas/<name>.schema.json; complex numbers are [re, im] pairs everywhere.

The documents are real outputs: every verb run once on a small plant (a double
integrator with a [robustness] table; tests/conftest.py, ``verb_outputs``)."""

import json
from pathlib import Path

import numpy as np
import pytest

from schema_check import errors
from ude_design.jsonout import SCHEMAS, document, dumps, encode, schema_id

ROOT = Path(__file__).resolve().parents[1]
SCHEMA_DIR = ROOT / "docs" / "schemas"


def schema(name: str) -> dict:
    return json.loads((SCHEMA_DIR / f"{name}.schema.json").read_text())


@pytest.fixture(scope="module")
def outputs(verb_outputs):
    """``[(where, document)]``: what each verb prints with --json and every JSON file the
    verbs wrote (tests/conftest.py, ``verb_outputs``)."""
    return verb_outputs["documents"]
@pytest.mark.slow
def test_every_output_names_its_schema_and_validates(outputs):
    seen = set()
    for where, doc in outputs:
        assert isinstance(doc, dict) and next(iter(doc)) == "schema" or where.endswith(
            "manifest.json"), f"{where}: 'schema' is not its first key"
        name = doc["schema"].split("/")[1]
        assert doc["schema"] == schema_id(name), where
        problems = errors(doc, schema(name))
        assert not problems, f"{where}: {problems[:5]}"
        seen.add(name)
    # every kind of document was met, but those of the board, the cache and benchmarks
    # target needs the cross toolchain, tune a search (tests/test_tune.py validates its JSON)
    assert seen == set(SCHEMAS) - {"target", "cache-record", "benchmark", "tune"}, seen


@pytest.mark.slow
def test_complex_numbers_are_pairs_in_every_output(outputs):
    """Under the keys that hold eigenvalues, poles and zeros, every leaf is [re, im]
    (summary.json held them as strings, the manifest's filter poles as bare reals)."""
    keys = {"eigenvalues", "poles", "zeros", "requested", "achieved", "estimator_poles"}
    depth = {"eigenvalues": 2, "poles": 1, "zeros": 1, "requested": 2, "achieved": 2,
             "estimator_poles": 2}
    found = 0

    def pairs(v, levels):
        if levels == 0:
            return [v]
        return [p for x in v for p in pairs(x, levels - 1)]

    def walk(v, where):
        nonlocal found
        if isinstance(v, dict):
            for k, x in v.items():
                if k in keys and x is not None and not isinstance(x, dict):
                    for p in pairs(x, depth[k]):
                        found += 1
                        assert isinstance(p, list) and len(p) == 2 and all(
                            isinstance(c, float) for c in p), f"{where}.{k}: {p!r}"
                elif k == "eigenvalues" and isinstance(x, dict):
                    for s, vals in x.items():
                        for p in vals or []:
                            found += 1
                            assert isinstance(p, list) and len(p) == 2, f"{where}.{k}.{s}: {p!r}"
                else:
                    walk(x, f"{where}.{k}")
        elif isinstance(v, list):
            for x in v:
                walk(x, where)
    for where, doc in outputs:
        walk(doc, where)
    assert found > 50


def test_the_committed_outputs_validate():
    """generated/ (the paper's libraries) and benchmarks/results/ carry their schema."""
    files = sorted((ROOT / "generated").rglob("manifest.json")) + sorted(
        (ROOT / "benchmarks" / "results").glob("*.json"))
    assert len(files) >= 4 + 9
    for f in files:
        doc = json.loads(f.read_text())
        name = doc["schema"].split("/")[1]
        assert name == ("manifest" if f.name == "manifest.json" else "benchmark")
        assert not errors(doc, schema(name)), f


def test_the_schema_folder_and_the_registry_agree():
    files = {p.name[:-len(".schema.json")] for p in SCHEMA_DIR.glob("*.schema.json")}
    assert files == set(SCHEMAS)
    for name in SCHEMAS:
        s = schema(name)
        assert s["$id"] == schema_id(name) and s["properties"]["schema"] == {"const": schema_id(name)}
        assert "schema" in s["required"]
    readme = (SCHEMA_DIR / "README.md").read_text()
    for name in SCHEMAS:
        assert f"`{name}`" in readme, name


@pytest.mark.slow
def test_the_schemas_are_valid_json_schema_where_jsonschema_is_installed(outputs):
    """A second validator, when installed (it is not a dependency): the schemas are valid
    draft 2020-12 schemas and it agrees with tests/schema_check.py on every output."""
    jsonschema = pytest.importorskip("jsonschema")
    for name in SCHEMAS:
        jsonschema.Draft202012Validator.check_schema(schema(name))
    for where, doc in outputs:
        name = doc["schema"].split("/")[1]
        assert not list(jsonschema.Draft202012Validator(schema(name)).iter_errors(doc)), where


def test_the_validator_refuses_what_breaks_a_schema():
    s = schema("summary")
    good = {"schema": "ude-design/summary/1", "eigenvalues": {"implemented": [[-1.0, 2.0]]}}
    required = [k for k in s["required"] if k not in good]
    assert errors(good, s) == [f"$: no {k!r}" for k in required]
    bad = dict(good, eigenvalues={"implemented": ["-1+2j"]})        # the old string form
    assert "$.eigenvalues.implemented: ['-1+2j'] matches none of anyOf" in errors(bad, s)
    bad = dict(good, schema="ude-design/summary/0")
    assert "$.schema: 'ude-design/summary/0' is not 'ude-design/summary/1'" in errors(bad, s)
    pair = {"$defs": s["$defs"], "type": "array", "items": {"$ref": "#/$defs/complex"}}
    assert errors([[1.0, 2.0]], pair) == []
    assert errors(["-1+2j"], pair) == ["$[0]: str '-1+2j' is not array"]
    assert errors([[1.0]], pair) == ["$[0]: 1 items, fewer than 2"]
    assert errors([[1.0, 2.0, 3.0]], pair) == ["$[0]: 3 items, more than 2"]
    assert errors([[1.0, True]], pair) == ["$[0][1]: bool True is not number"]
    with pytest.raises(ValueError, match="outside the checked subset"):
        errors({}, {"type": "object", "minProperties": 1})


def test_encode_writes_complex_numbers_as_pairs_and_numpy_as_python():
    got = encode({"z": 1 - 2j, "real": complex(3.0, 0.0), "arr": np.array([1j, 2.0]),
                  "f": np.float32(0.5), "i": np.int64(3), "b": np.bool_(True), "t": (1, 2),
                  "nested": [{"p": np.complex128(-1 + 0.5j)}], 4: None})
    assert got == {"z": [1.0, -2.0], "real": [3.0, 0.0], "arr": [[0.0, 1.0], [2.0, 0.0]],
                   "f": 0.5, "i": 3, "b": True, "t": [1, 2], "nested": [{"p": [-1.0, 0.5]}],
                   "4": None}
    assert type(got["i"]) is int and type(got["f"]) is float and got["b"] is True
    with pytest.raises(TypeError, match="cannot write a object to JSON"):
        encode(object())


def test_document_puts_the_schema_first_and_dumps_refuses_nan():
    doc = document("metrics", {"cases": [], "schema": "ignored"})
    assert list(doc) == ["schema", "cases"] and doc["schema"] == "ude-design/metrics/1"
    assert dumps("metrics", {"cases": []}) == '{\n  "schema": "ude-design/metrics/1",\n  "cases": []\n}\n'
    with pytest.raises(ValueError):
        dumps("metrics", {"cases": [float("nan")]})
    with pytest.raises(KeyError):
        schema_id("no-such-document")


@pytest.mark.slow
def test_run_and_report_write_report_html_with_every_figure_embedded(verb_outputs):
    """report.html (tests/test_report_html.py) of the verbs' own runs: here, beside the
    other tests of ``verb_outputs``, so one test process runs the verbs once."""
    import base64
    import re

    from conftest import VERB_PLANT_DESCRIPTION
    from test_report_html import ATTRS, TAGS, parse
    for verb in ("run", "report"):
        folder = verb_outputs["folder"] / verb
        page = (folder / "report.html").read_text(encoding="utf-8")
        p = parse(page)
        assert set(p.tags) <= TAGS and p.attrs <= ATTRS and "<script" not in page
        figures = sorted(f.name for f in folder.glob("*.png"))
        assert figures
        assert sorted(p.srcs) == sorted(
            "data:image/png;base64," + base64.b64encode((folder / f).read_bytes()).decode()
            for f in figures)
        assert not re.search(r"(src|href)=\"(?!data:)", page)      # nothing fetched
        # the verb owns it: listed in the folder's manifest
        assert "report.html" in json.loads((folder / ".ude-design-files.json").read_text())["files"]
    # run's report quotes the plant's description: as text
    assert VERB_PLANT_DESCRIPTION in "".join(
        parse((verb_outputs["folder"] / "run" / "report.html").read_text()).text)

