"""Typed exceptions of ude-design.

Every error a user can cause is one of these. They subclass the builtin
exception that fits (``ValueError`` for bad input), so callers can catch either.
Messages name the offending input and say what would be valid; the command line
prints them as one line ``error: ...`` and exits with code 2.
"""

from __future__ import annotations

__all__ = [
    "UdeDesignError",
    "PlantError",
    "NotAffineError",
    "PlantFileError",
    "ExpressionError",
    "AnalysisError",
    "RelativeDegreeError",
    "DesignError",
    "CodegenError",
    "BuildError",
    "VerificationError",
    "SimulationError",
    "OutputError",
    "TuneError",
    "require",
]


class UdeDesignError(Exception):
    """Base class of every error raised by ude-design on purpose."""


class PlantError(UdeDesignError, ValueError):
    """A plant model is malformed (unknown symbols, duplicates, shapes, values)."""


class NotAffineError(PlantError):
    """The dynamics are not affine in the inputs (eq. 1, 40 do not apply)."""


class PlantFileError(UdeDesignError, ValueError):
    """A plant file (TOML) is malformed or has an invalid entry."""


class ExpressionError(PlantFileError, PlantError):
    """An expression string is refused by the restricted parser.

    Both a plant-file error and a plant error: the same strings reach the parser
    from a plant file and from :func:`ude_design.model.plant.make_plant`.
    """


class AnalysisError(UdeDesignError, ValueError):
    """The input-output analysis cannot be carried out for this plant."""


class RelativeDegreeError(AnalysisError):
    """The relative degree does not exist (an input never reaches an output)."""


class DesignError(UdeDesignError, ValueError):
    """A controller design request is invalid or cannot be met."""


class CodegenError(UdeDesignError, ValueError):
    """The C library cannot be generated or written as requested."""


class BuildError(UdeDesignError, RuntimeError):
    """A C compiler run failed."""


class VerificationError(UdeDesignError, RuntimeError):
    """A verification could not be carried out (not: it ran and failed)."""


class SimulationError(UdeDesignError, ValueError):
    """A simulation request is invalid."""


class OutputError(UdeDesignError, ValueError):
    """An output folder cannot be written (a file in the way, foreign files, no permission)."""


class TuneError(UdeDesignError, ValueError):
    """A tuning request is invalid (a structure with nothing to tune, a bad ``[tune]`` table)."""


def require(value, kind, what: str, error: type = UdeDesignError, expected: str | None = None):
    """``value`` when it is an instance of ``kind``, else ``error`` naming ``what``.

    The entry check of the public API: a wrong object (``None``, a string for a list, a
    design for a plant) is refused with the project's own error instead of surfacing as
    an ``AttributeError`` or ``TypeError`` from deep inside.

    Parameters
    ----------
    value : object
        The argument.
    kind : type or tuple of type
        What it must be.
    what : str
        The argument's name, for the message.
    error : type, default UdeDesignError
        The :class:`UdeDesignError` subclass to raise.
    expected : str, optional
        How to describe ``kind`` (default: the class names).

    Returns
    -------
    object
        ``value``.

    Raises
    ------
    UdeDesignError
        (``error``) when ``value`` is not a ``kind``.
    """
    if isinstance(value, kind):
        return value
    if expected is None:
        kinds = kind if isinstance(kind, tuple) else (kind,)
        expected = " or ".join(k.__name__ for k in kinds)
    shown = repr(value)
    if len(shown) > 60:
        shown = shown[:57] + "..."
    article = "an" if expected[:1].lower() in "aeiou" else "a"
    raise error(f"{what} must be {article} {expected}, got {type(value).__name__} {shown}")
