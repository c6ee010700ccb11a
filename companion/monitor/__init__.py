"""The fleet monitor: what an operator on the ground looks at.

It listens to one fleet's bus (``fleet/<fleet>/**`` plus liveliness tokens), or to every
fleet's (``fleet/**``: the airspace), like any other member, but never publishes: a live
table (``table``), a browser page (``web``), an MCAP recording (``record``, ``codec``). ``model``
turns bus samples into the fleet state all views share. A recording's replay onto the bus and its
report are ``fleet-sim`` commands
(:mod:`sim.replay`, :mod:`sim.report`): the monitor imports nothing from ``sim``.
"""
