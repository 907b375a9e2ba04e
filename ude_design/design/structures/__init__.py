"""The controller structures, one module each, and their registry.

Every stage that needs to know something about a structure (what it measures,
whether it has an observer, its measurement fallback in the C, its eq. 36 block,
whether it is discrete-native, how its estimator is designed and its controller
built) asks the registry: ``get(design.structure)`` returns its
:class:`~ude_design.design.structures.base.Structure`.

Adding an estimator is one module defining a ``Structure`` subclass plus one
:func:`register` call below (see ``docs/architecture.md``).

==================== ====================== ========== ===============================
structure            measures               estimator  equations
==================== ====================== ========== ===============================
``iol``              states                 none       eq. 4
``iol_ude``          states                 UDE        eqs. 10-18
``iol_udem``         output derivatives     UDE        eqs. 21-24
``observer_iol_udem``outputs                observer   eqs. 27-28, 38-39 (the paper's)
                                            + UDE
``observer_iol_eso`` outputs                ESO        linear ADRC, order lambda + 1
``iol_tdc``          output derivatives     TDC        d one sample late (discrete)
==================== ====================== ========== ===============================
"""

from __future__ import annotations

from ...errors import DesignError
from .base import (ControllerModel, Estimator, EstimatorRequest, MEASURES, REALISATIONS, Structure,
                   output_doc, output_unit)

__all__ = ["Structure", "ControllerModel", "Estimator", "EstimatorRequest", "REALISATIONS",
           "MEASURES", "register", "get", "names", "of", "output_doc", "output_unit"]

_REGISTRY: dict = {}


def register(structure: Structure) -> Structure:
    """Add ``structure`` to the registry (its ``name`` must be new).

    Parameters
    ----------
    structure : Structure

    Returns
    -------
    Structure
        The same object.

    Raises
    ------
    ValueError
        A structure of that name is registered already, or its ``measures`` or
        ``model`` is not one the stages know.
    """
    if structure.name in _REGISTRY:
        raise ValueError(f"structure {structure.name!r} is registered already")
    if structure.measures not in MEASURES:
        raise ValueError(f"structure {structure.name!r}: measures {structure.measures!r} is not one "
                         f"of {', '.join(MEASURES)}")
    if structure.model not in ("iol", "ude_form"):
        raise ValueError(f"structure {structure.name!r}: model {structure.model!r} is not iol or ude_form")
    _REGISTRY[structure.name] = structure
    return structure


def names() -> tuple:
    """The registered structure names, in registration order."""
    return tuple(_REGISTRY)


def get(name: str, where: str = "structure") -> Structure:
    """The structure named ``name``.

    Raises
    ------
    DesignError
        ``name`` is not registered; the message lists the valid names.
    """
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise DesignError(f"{where} {name!r} is not one of {', '.join(_REGISTRY)}") from None


_EXACT_VIEWS: dict = {}


def of(design) -> Structure:
    """The structure of a design (or of anything with a ``structure`` name).

    For a design with ``discretization = "exact"`` this is the structure seen as
    discrete-native (:attr:`Structure.discrete_native`): the controller is its own
    sampled map, and :meth:`Structure.linear_controller_at` redesigns it at another
    sample time (its gains depend on ``T``).
    """
    st = get(design.structure)
    if getattr(design, "discretization", None) != "exact" or st.discrete_native:
        return st
    view = _EXACT_VIEWS.get(st.name)
    if view is None:
        def linear_controller_at(self, d, T):
            return self.exact_linear_controller(d, T)
        cls = type(type(st).__name__ + "Exact", (type(st),),
                   {"discrete_native": True, "linear_controller_at": linear_controller_at})
        view = _EXACT_VIEWS[st.name] = cls()
    return view


def _register_builtins() -> None:
    from .iol import Iol
    from .iol_ude import IolUde
    from .iol_udem import IolUdem
    from .observer_iol_udem import ObserverIolUdem
    from .observer_iol_eso import ObserverIolEso
    from .iol_tdc import IolTdc
    for cls in (Iol, IolUde, IolUdem, ObserverIolUdem, ObserverIolEso, IolTdc):
        register(cls())


_register_builtins()
