"""The service runtime: binds a transport-free service to a bus and a clock.

* :mod:`.service` - the base class a service's logic derives from and the
  context it is given (clock, random generator, publishing);
* :mod:`.bus` - two buses with one API: an in-process bus and Zenoh;
* :mod:`.node` - one service bound to a bus: validation, counters, status,
  lockstep or real-time clock;
* :mod:`.lockstep` - the conductor that drives deterministic lockstep runs;
* :mod:`.host` - the event loop of a process hosting one or more nodes.
"""
