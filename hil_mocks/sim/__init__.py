"""Device simulators driven by one simulated robot in a world of walls.

:class:`~hil_mocks.sim.simulation.Simulation` owns simulated time and steps the robot in fixed
ticks; devices (:mod:`.encoder_board`, :mod:`.rangefinder`) emit what the real device would at
their own rates through a link (:mod:`.links`: the python-can virtual bus, an SLCAN adapter on a
pty, a pty, a list). :class:`~hil_mocks.sim.runner.RealTimeRunner` runs it all in a thread
against the host clock for ``hil record``; tests call ``step(dt)`` themselves.
"""
