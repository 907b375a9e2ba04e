"""The restricted expression parser: what it accepts, what it refuses, and that it never evaluates."""
from __future__ import annotations

import builtins

import pytest
import sympy as sp

from ude_design.errors import ExpressionError, PlantFileError, UdeDesignError
from ude_design.model.expressions import parse_expression

x, y = sp.symbols("x y", real=True)
SYMBOLS = {"x": x, "y": y}


def parse(text):
    return parse_expression(text, "dynamics of 'x'", SYMBOLS)


# ------------------------------------------------------------------ accepted
@pytest.mark.parametrize("text, expected", [
    ("sin(x)", sp.sin(x)),
    ("cos(x)", sp.cos(x)),
    ("tan(x)", sp.tan(x)),
    ("exp(x)", sp.exp(x)),
    ("log(x)", sp.log(x)),
    ("sqrt(x)", sp.sqrt(x)),
    ("Abs(x)", sp.Abs(x)),
    ("abs(x)", sp.Abs(x)),
    ("sign(x)", sp.sign(x)),
    ("tanh(x)", sp.tanh(x)),
    ("asin(x) + acos(x) + atan(x)", sp.asin(x) + sp.acos(x) + sp.atan(x)),
    ("sinh(x) - cosh(x)", sp.sinh(x) - sp.cosh(x)),
    ("atan2(y, x)", sp.atan2(y, x)),
    ("Min(x, y) + Max(x, y)", sp.Min(x, y) + sp.Max(x, y)),
    ("pi*x", sp.pi * x),
    ("exp(1)**x", sp.exp(x)),
    ("2*x**2 - 3*x + 1", 2 * x ** 2 - 3 * x + 1),
    ("-x**2", -(x ** 2)),
    ("(-x)**2", x ** 2),
    ("2**-1*x", x / 2),
    ("x - y - 1", x - y - 1),
    ("x/y/2", x / (2 * y)),
    ("+x", x),
    ("  x + y  ", x + y),
])
def test_accepted(text, expected):
    got = parse(text)
    assert sp.simplify(got - expected) == 0


def test_numbers():
    assert parse("2") == sp.Integer(2) and isinstance(parse("2"), sp.Integer)
    assert isinstance(parse("0.75"), sp.Float) and float(parse("0.75")) == 0.75
    assert float(parse("1e-3")) == 1e-3
    assert parse("10**3") == 1000
    # exact rational arithmetic on integer literals
    assert parse("1/3") == sp.Rational(1, 3)


def test_symbols_are_the_given_ones():
    got = parse("x*y")
    assert got.free_symbols == {x, y}
    assert all(s.is_real for s in got.free_symbols)


def test_functions_of_expressions_nest():
    got = parse("sin(cos(x)*exp(-y)) + atan2(sqrt(x**2 + 1), 2)")
    assert sp.simplify(got - (sp.sin(sp.cos(x) * sp.exp(-y)) + sp.atan2(sp.sqrt(x ** 2 + 1), 2))) == 0


# ------------------------------------------------------------------ refused
@pytest.mark.parametrize("text, pattern", [
    ("foo(x)", r"unknown function 'foo'"),
    ("exec('1')", r"unknown function 'exec'"),
    ("eval('1')", r"unknown function 'eval'"),
    ("open('f')", r"unknown function 'open'"),
    ("getattr(x, 'a')", r"unknown function 'getattr'"),
    ("__import__('os')", r"unknown function '__import__'"),
    ("x.__class__", r"attribute access '\.__class__'"),
    ("(1).real", r"attribute access '\.real'"),
    ("sin.__call__(x)", r"only calls of the allowed functions by name"),
    ("sin(x)(1)", r"only calls of the allowed functions by name"),
    ("lambda: 1", r"Lambda is not allowed"),
    ("x[0]", r"subscripts are not allowed"),
    ("[x for x in y]", r"ListComp is not allowed"),
    ("{x for x in y}", r"SetComp is not allowed"),
    ("(x for x in y)", r"GeneratorExp is not allowed"),
    ("'abc'", r"only real numbers are allowed, got 'abc'"),
    ("b'abc'", r"only real numbers are allowed"),
    ("f'{x}'", r"JoinedStr is not allowed"),
    ("sin(x=1)", r"keyword arguments to 'sin' are not allowed"),
    ("sin(*x)", r"starred arguments to 'sin' are not allowed"),
    ("a=1", r"syntax error"),
    ("import os", r"syntax error"),
    ("x; y", r"syntax error"),
    ("x +", r"syntax error"),
    ("(y := 1)", r"NamedExpr is not allowed"),
    ("x if y else 1", r"IfExp is not allowed"),
    ("x < y", r"Compare is not allowed"),
    ("x and y", r"BoolOp is not allowed"),
    ("not x", r"operator Not is not allowed"),
    ("~x", r"operator Invert is not allowed"),
    ("x % 2", r"operator Mod is not allowed"),
    ("x // 2", r"operator FloorDiv is not allowed"),
    ("x @ y", r"operator MatMult is not allowed"),
    ("x << 1", r"operator LShift is not allowed"),
    ("(x, y)", r"Tuple is not allowed"),
    ("[x]", r"List is not allowed"),
    ("{x: 1}", r"Dict is not allowed"),
    ("1j", r"only real numbers are allowed"),
    ("True", r"only real numbers are allowed"),
    ("None", r"only real numbers are allowed"),
    ("...", r"only real numbers are allowed"),
    ("1e999", r"not finite"),
    ("sin", r"function 'sin' used without arguments"),
    ("atan2(x)", r"'atan2' takes 2 argument\(s\), got 1"),
    ("sin(x, y)", r"'sin' takes 1 argument\(s\), got 2"),
    ("z + x", r"unknown name 'z'"),
    ("I*x", r"unknown name 'I'"),  # SymPy's imaginary unit is not a constant here
    ("oo", r"unknown name 'oo'"),
    ("t", r"unknown name 't'"),  # only the symbols given (t is given by make_plant)
    ("", r"empty expression"),
    ("   ", r"empty expression"),
])
def test_refused(text, pattern):
    with pytest.raises(ExpressionError, match=pattern) as info:
        parse(text)
    message = str(info.value)
    assert message.startswith("dynamics of 'x': ")  # says where the text came from
    assert "Traceback" not in message


def test_unknown_name_lists_valid_names():
    with pytest.raises(ExpressionError) as info:
        parse("z")
    assert "valid names: x, y" in str(info.value)


def test_unknown_function_lists_allowed_functions():
    with pytest.raises(ExpressionError) as info:
        parse("gamma(x)")
    for name in ("sin", "cos", "tan", "exp", "log", "sqrt", "Abs", "sign", "tanh", "atan2"):
        assert name in str(info.value)


def test_error_types():
    assert issubclass(ExpressionError, PlantFileError)
    assert issubclass(ExpressionError, UdeDesignError)
    assert issubclass(ExpressionError, ValueError)


def test_non_string_input():
    with pytest.raises(ExpressionError, match="expected an expression string"):
        parse_expression(1.5, "what", SYMBOLS)


def test_length_limit():
    from ude_design.model.expressions import MAX_EXPRESSION_LENGTH
    text = "x+" * (MAX_EXPRESSION_LENGTH // 2) + "x"
    with pytest.raises(ExpressionError, match="longer than"):
        parse(text)


def test_deep_nesting_is_a_typed_error():
    # within the length limit, but deeper than Python's parser/recursion allows
    for text in ("-" * 5000 + "x", "+".join(["x"] * 4000), "*".join(["x"] * 1500)):
        with pytest.raises(ExpressionError, match="nested too deeply"):
            parse(text)


@pytest.mark.timeout(120)          # computing any of them would take hours: a hang guard
@pytest.mark.parametrize("text", ["10**10**8", "10**-10**8", "(3/2)**(10**9)", "7**(10**8/3)"])
def test_huge_exact_powers_refused_without_computing_them(text):
    # how quickly: benchmarks/error_latency.py
    with pytest.raises(ExpressionError, match="too large"):
        parse(text)


def test_moderate_powers_still_exact():
    assert parse("2**100") == 2 ** 100
    assert parse("(-1)**(10**10)") == 1
    assert parse("x**(10**8)") == x ** (10 ** 8)


# ------------------------------------------------------------------ no eval
def test_no_eval_or_exec_is_used(monkeypatch):
    calls = []

    def trap(*args, **kwargs):
        calls.append(args)
        raise AssertionError("eval/exec must not be called")

    monkeypatch.setattr(builtins, "eval", trap)
    monkeypatch.setattr(builtins, "exec", trap)
    got = parse("sin(x)*y + 2**3 - pi")
    assert sp.simplify(got - (sp.sin(x) * y + 8 - sp.pi)) == 0
    with pytest.raises(ExpressionError):
        parse("__import__('os').system('true')")
    assert calls == []


def test_side_effects_never_happen(tmp_path, monkeypatch):
    marker = tmp_path / "marker"
    monkeypatch.chdir(tmp_path)
    attempts = [
        f"open({str(marker)!r}, 'w')",
        f"__import__('pathlib').Path({str(marker)!r}).touch()",
        f"__import__('os').system('touch {marker}')",
        f"[open({str(marker)!r}, 'w') for _ in (1,)]",
        f"(lambda: open({str(marker)!r}, 'w'))()",
        "().__class__.__base__.__subclasses__()",
    ]
    for text in attempts:
        with pytest.raises(ExpressionError):
            parse(text)
    assert not marker.exists()


def test_names_from_symbols_shadow_nothing_dangerous():
    # a symbol called like a Python builtin is just a symbol
    s = sp.Symbol("open", real=True)
    got = parse_expression("open + 1", "what", {"open": s})
    assert got == s + 1
    with pytest.raises(ExpressionError, match="unknown function 'open'"):
        parse_expression("open(1)", "what", {"open": s})
