"""Plant files (TOML) and the built-in plants.

A plant file holds the plant (``[plant]``) and, optionally, the settings of later
stages (``[design]``, ``[simulation]``, ``[verify]``), which those stages validate.
Expressions are strings read by the restricted parser of
:mod:`ude_design.model.expressions` (never ``eval``). The format is documented in
README.md; ``examples/`` holds complete files, among them the built-in plants.

Built-in plants are named on the command line by ``wing-rock`` (plant
``wing_rock``) and ``srv02``; see :mod:`ude_design.model.plants`.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Mapping

from ..errors import PlantError, PlantFileError, require
from ..inert import check_label
from ..resources import examples_dir

if TYPE_CHECKING:   # .plant imports sympy: loaded when a file is parsed, so that
    from .plant import Plant   # resolve_plant_source (the CLI's first check) stays light

__all__ = ["PlantFile", "load_plant_file", "load_plant", "parse_plant_file", "BUILTIN_PLANTS",
           "resolve_plant_source"]

#: Command-line name -> file under examples/.
BUILTIN_PLANTS = {"wing-rock": "wing_rock.toml", "wing_rock": "wing_rock.toml",
                  "srv02": "srv02.toml"}

_TOP_KEYS = {"name", "description", "plant", "design", "simulation", "verify", "robustness", "tune"}
_PLANT_KEYS = {"states", "inputs", "outputs", "output_names", "operating_point", "operating_input",
               "units", "descriptions", "dynamics", "nominal", "true", "scales", "time_unit"}
_REQUIRED_PLANT_KEYS = ("states", "inputs", "outputs", "dynamics")


def _freeze(value):
    if isinstance(value, Mapping):
        return MappingProxyType({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, list):
        return tuple(_freeze(v) for v in value)
    return value


def thaw(value):
    """A plain ``dict``/``list`` copy of a frozen table."""
    if isinstance(value, Mapping):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return [thaw(v) for v in value]
    return value


@dataclass(frozen=True)
class PlantFile:
    """A loaded plant file.

    Attributes
    ----------
    plant : Plant
    description : str
    design, simulation, verify : mapping
        The raw (read-only) tables for the later stages; empty when absent.
    source : str
        The path, or ``builtin:<name>``.
    robustness : mapping
        The raw ``[robustness]`` table (:mod:`ude_design.sim.robustness.spec`).
    tune : mapping
        The raw ``[tune]`` table (:mod:`ude_design.tune.settings`).
    """

    plant: Plant
    description: str = ""
    design: Mapping = field(default_factory=lambda: MappingProxyType({}))
    simulation: Mapping = field(default_factory=lambda: MappingProxyType({}))
    verify: Mapping = field(default_factory=lambda: MappingProxyType({}))
    source: str = ""
    robustness: Mapping = field(default_factory=lambda: MappingProxyType({}))
    tune: Mapping = field(default_factory=lambda: MappingProxyType({}))


def _table(doc: Mapping, key: str, where: str) -> Mapping:
    value = doc.get(key, {})
    if not isinstance(value, Mapping):
        raise PlantFileError(f"{where}{key} must be a table")
    return value


def _string_list(doc: Mapping, key: str) -> list:
    value = doc.get(key)
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise PlantFileError(f"plant.{key} must be a non-empty list of strings")
    return value


def _num_map(table: Mapping, where: str) -> dict:
    out = {}
    for k, v in table.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 or v == float("inf"):
            raise PlantFileError(f"{where}.{k} must be a positive number (a typical magnitude "
                                 f"of {k}), got {v!r}")
        out[k] = float(v)
    return out


def _time_unit(value) -> str:
    from .plant import TIME_UNITS
    if value not in TIME_UNITS:
        raise PlantFileError(f"plant.time_unit must be one of {', '.join(TIME_UNITS)}, got {value!r}")
    return value


def _str_map(table: Mapping, where: str) -> dict:
    for k, v in table.items():
        if not isinstance(v, str):
            raise PlantFileError(f"{where}.{k} must be a string, got {v!r}")
    return dict(table)


def parse_plant_file(doc: Mapping, source: str = "<plant file>") -> PlantFile:
    """Build a :class:`PlantFile` from a parsed TOML document.

    Raises
    ------
    PlantFileError
        For missing or unknown keys and malformed entries; plant errors are
        re-raised as ``PlantFileError`` prefixed with ``source``.
    """
    try:
        return _parse(doc, source)
    except PlantFileError as exc:
        raise PlantFileError(f"{source}: {exc}") from None
    except PlantError as exc:
        raise PlantFileError(f"{source}: {exc}") from None


def _parse(doc: Mapping, source: str) -> PlantFile:
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise PlantFileError(
            f"unknown top-level key(s) {', '.join(unknown)}; valid: {', '.join(sorted(_TOP_KEYS))}"
        )
    name = doc.get("name")
    if not isinstance(name, str):
        raise PlantFileError(("'name' is missing" if name is None else f"'name' = {name!r} is not a string")
                             + " (a string [a-z][a-z0-9_]*, the C prefix)")
    if "plant" not in doc:
        raise PlantFileError("the [plant] table is missing")
    plant_t = _table(doc, "plant", "")
    unknown = sorted(set(plant_t) - _PLANT_KEYS)
    if unknown:
        raise PlantFileError(
            f"unknown key(s) in [plant]: {', '.join(unknown)}; valid: {', '.join(sorted(_PLANT_KEYS))}"
        )
    for key in _REQUIRED_PLANT_KEYS:
        if key not in plant_t:
            raise PlantFileError(f"plant.{key} is missing")
    dynamics = _table(plant_t, "dynamics", "plant.")
    for k, v in dynamics.items():
        if not isinstance(v, (str, int, float)) or isinstance(v, bool):
            raise PlantFileError(f"plant.dynamics.{k} must be an expression string, got {v!r}")
    nominal = _table(plant_t, "nominal", "plant.")
    true = _table(plant_t, "true", "plant.")
    output_names = plant_t.get("output_names")
    if output_names is not None and (not isinstance(output_names, list)
                                     or not all(isinstance(v, str) for v in output_names)):
        raise PlantFileError("plant.output_names must be a list of strings")
    description = doc.get("description", "")
    check_label(description, "'description'", error=PlantFileError, multiline=True, max_len=4000)
    from .plant import make_plant
    plant = make_plant(
        name,
        states=_string_list(plant_t, "states"),
        inputs=_string_list(plant_t, "inputs"),
        outputs=_string_list(plant_t, "outputs"),
        dynamics=dict(dynamics),
        nominal=dict(nominal),
        true=dict(true),
        operating_point=dict(_table(plant_t, "operating_point", "plant.")),
        operating_input=(dict(_table(plant_t, "operating_input", "plant."))
                         if "operating_input" in plant_t else None),
        units=_str_map(_table(plant_t, "units", "plant."), "plant.units"),
        descriptions=_str_map(_table(plant_t, "descriptions", "plant."), "plant.descriptions"),
        output_names=output_names,
        scales=_num_map(_table(plant_t, "scales", "plant."), "plant.scales"),
        time_unit=_time_unit(plant_t.get("time_unit", "s")),
    )
    return PlantFile(
        plant=plant,
        description=description,
        design=_freeze(dict(_table(doc, "design", ""))),
        simulation=_freeze(dict(_table(doc, "simulation", ""))),
        verify=_freeze(dict(_table(doc, "verify", ""))),
        source=source,
        robustness=_freeze(dict(_table(doc, "robustness", ""))),
        tune=_freeze(dict(_table(doc, "tune", ""))),
    )


def resolve_plant_source(spec: str | Path) -> Path:
    """The file behind a built-in name or a path.

    Raises
    ------
    PlantFileError
        When ``spec`` is neither a built-in name nor an existing file.
    """
    require(spec, (str, Path), "plant", PlantFileError, "built-in name or a path")
    key = str(spec)
    if key in BUILTIN_PLANTS:
        return examples_dir() / BUILTIN_PLANTS[key]
    path = Path(spec)
    if not path.is_file():
        names = ", ".join(sorted(k for k in BUILTIN_PLANTS if "_" not in k or k == "srv02"))
        raise PlantFileError(
            f"plant {key!r} is neither a built-in plant ({names}) nor an existing file"
        )
    return path


def load_plant_file(spec: str | Path) -> PlantFile:
    """Load a plant file by path or built-in name (``wing-rock``, ``srv02``).

    Parameters
    ----------
    spec : str or pathlib.Path
        A built-in name or the path of a TOML plant file (``docs/plant-file.md``).

    Returns
    -------
    PlantFile
        The validated plant and the raw (read-only) tables of the later stages.

    Raises
    ------
    PlantFileError
        For a ``spec`` that is neither, unreadable files, files that are not UTF-8,
        invalid TOML and invalid content (the message begins with the file's path).
    """
    path = resolve_plant_source(spec)
    key = str(spec)
    source = f"builtin:{key}" if key in BUILTIN_PLANTS else str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise PlantFileError(f"{path}: cannot be read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise PlantFileError(f"{path}: is not UTF-8 text (byte {exc.start})") from None
    try:
        doc: dict[str, Any] = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PlantFileError(f"{path}: invalid TOML ({exc})") from None
    return parse_plant_file(doc, source)


def load_plant(spec: str | Path) -> Plant:
    """The :class:`Plant` of a plant file or built-in name."""
    return load_plant_file(spec).plant
