"""Monte Carlo safety evaluation (``fleet-sim encounters``): encounters drawn from a seeded
model (:mod:`.model`), flown in batches with the method, with no avoidance and with RVO2-3D
(:mod:`.flight`), on Dask distributed (:mod:`.run`); see docs/encounters.md."""
