"""Code shared by services that has no transport in it.

* :mod:`.fuzzy` -- fuzzy numbers as alpha-cuts, angles, ``mid`` and the two angle wraps;
* :mod:`.arbiter` -- the bid :class:`~.arbiter.Arbiter` (the Coordinator and the Communicator run it);
* :mod:`.landmarks` -- one picture of the landmarks from the three sighting streams;
* :mod:`.robot` -- the robot's size, the camera head's limits, the time step, the landmarks' sizes.
"""
