"""Tools that tap live traffic: ``qnav ls``, ``tap``, ``hz``, ``record``, ``replay``, ``rerun``, ``param``;
and a real camera's tools: ``qnav labels`` (printable labels), ``calibrate``
(chessboard calibration), ``camera`` (the camera driver that publishes the
base's frames) and ``detect`` (Vision on image files).

They are plain Zenoh clients of the bus, like any service, but they declare
no liveliness token and publish nothing (except ``replay`` and ``param``).
Every one of them closes its session on every exit path: Ctrl-C, SIGTERM,
``--count``, ``--duration``, a closed pipe.  The command line
(``services/cli.py``) parses their options and hands each its
:class:`~services.runtime.bus.BusOptions` as ``a.bus``.
"""
