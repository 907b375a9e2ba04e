"""The analysis cached by content across verbs (ude_design.model.analysis_cache)."""

from __future__ import annotations

import pickle
import warnings

import pytest

from ude_design.model.analysis import analyze
from ude_design.model.analysis_cache import analysis_key, cached_analysis
from ude_design.model.plant import make_plant


def _plant(k: float = 2.0):
    return make_plant("cache_probe", states=["x", "v"], inputs=["u"], outputs=["x"],
                      dynamics={"x": "v", "v": "-k*x - 0.3*v + sin(x) + u"}, nominal={"k": k})


@pytest.fixture
def cache_home(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("UDE_DESIGN_ANALYSIS_CACHE", raising=False)
    return tmp_path / "ude-design" / "analysis"


def test_second_call_is_served_from_the_cache(cache_home, monkeypatch):
    p = _plant()
    reference = analyze(_plant()).to_dict()
    first = cached_analysis(p)
    files = sorted(f.name for f in cache_home.iterdir())
    assert len(files) == 2 and files[0].endswith(".pickle") and files[1].endswith(".pickle.json")
    # a hit computes nothing: analyze is not called again
    monkeypatch.setattr("ude_design.model.analysis.analyze",
                        lambda *a, **k: pytest.fail("analysed again"))
    second = cached_analysis(p)
    assert first.to_dict() == reference and second.to_dict() == reference


def test_key_follows_the_content():
    assert analysis_key(_plant(2.0), {}) == analysis_key(_plant(2.0), {})
    # a constant that differs in the 16th digit is another plant
    assert analysis_key(_plant(2.0), {}) != analysis_key(_plant(2.0 + 4e-16), {})
    assert analysis_key(_plant(), {}) != analysis_key(_plant(), {"known_linear": "none"})


def test_a_tampered_entry_is_not_loaded(cache_home):
    p = _plant(3.0)
    good = cached_analysis(p)
    obj = next(f for f in cache_home.iterdir() if f.name.endswith(".pickle"))
    # replace the entry by another plant's analysis: its hash no longer matches the
    # record, so it is computed again (and the entry rewritten)
    obj.write_bytes(pickle.dumps(analyze(_plant(5.0))))
    again = cached_analysis(p)
    assert again.to_dict() == good.to_dict()
    assert again.plant == p


def test_warnings_are_issued_on_a_hit(cache_home):
    # an output that only integrates another state: the analysis warns
    p = make_plant("warns", states=["th", "w"], inputs=["u"], outputs=["w"],
                   dynamics={"th": "w", "w": "-w + u"})
    with warnings.catch_warnings(record=True) as w1:
        warnings.simplefilter("always")
        cached_analysis(p)
    with warnings.catch_warnings(record=True) as w2:
        warnings.simplefilter("always")
        cached_analysis(p)
    texts = [str(w.message) for w in w1]
    assert texts and [str(w.message) for w in w2] == texts


def test_the_cache_can_be_turned_off(cache_home, monkeypatch):
    monkeypatch.setenv("UDE_DESIGN_ANALYSIS_CACHE", "0")
    cached_analysis(_plant(7.0))
    assert not cache_home.exists() or not any(cache_home.iterdir())
