"""The fleet monitor: what an operator on the ground looks at.

It listens to one fleet's bus (``fleet/<fleet>/**`` plus liveliness tokens) like any other
member, but never publishes: a live table (``table``), a browser page (``web``), an MCAP
recording (``record``), and, from a recording, a replay onto the bus (``replay``) or the
simulators' ``summary.json`` and figures (``report``). ``model`` turns bus samples into the
fleet state all views share.
"""
