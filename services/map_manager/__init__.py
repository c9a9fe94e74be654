"""The Map Manager (paper sections 3 and 5.1).

* :mod:`.service` -- :class:`MapManager`, the service;
* :mod:`.mapcore` -- :class:`MapCore`, the pure facade the service calls;
* :mod:`.beta` -- object-units and fuzzy beta-units (equations 1-3), with
  tight outer alpha-cuts and propagation to a fixed point;
* :mod:`.triangulation` -- the regions (section 3.3: the five constraints,
  incremental insertion of Figs. 8-10, collinearity of equation 4);
* :mod:`.topo` -- the topological graph and diverting targets (section 3.4,
  Figs. 11-12).
"""
from services.map_manager.mapcore import MapCore  # noqa: F401
from services.map_manager.service import MapManager, MapManagerParams  # noqa: F401
