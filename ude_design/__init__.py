"""ude-design: from a symbolic nonlinear plant to a verified UDE-based controller in embedded C.

Stages (each a documented function taking the frozen result of the one before):

* :func:`ude_design.plant.make_plant`, :func:`ude_design.plantfile.load_plant_file`
* :func:`ude_design.analysis.analyze`
"""

__version__ = "0.1.0"
