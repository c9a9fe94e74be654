"""The Map Manager library (paper section 3 and 5.1): pure, I/O-free.

* :mod:`.beta` -- object-units and fuzzy beta-units (equations 1-3), with
  tight outer alpha-cuts and propagation to a fixed point;
* :mod:`.triangulation` -- the regions (section 3.3: the five constraints,
  incremental insertion of Figs. 8-10, collinearity of equation 4);
* :mod:`.topo` -- the topological graph and diverting targets (section 3.4,
  Figs. 11-12);
* :mod:`.mapcore` -- :class:`MapCore`, the facade the service calls;
* :mod:`.bench` -- ``run_bench`` for ``qnav bench map``.
"""


def __getattr__(name):  # lazy, so that importing a submodule stays light
    if name == "MapCore":
        from services.map_manager.mapcore import MapCore

        return MapCore
    raise AttributeError(name)
