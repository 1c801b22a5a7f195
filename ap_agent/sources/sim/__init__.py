"""The road simulator's parts; the public entry point is :mod:`ap_agent.sources.simulator`.

- :mod:`.streams`: independent, seeded random streams, one per concern and time block.
- :mod:`.road`: the AP layout and subgrids of a scenario (:class:`SimulatedRoad`).
- :mod:`.traffic`: vehicle trips (entry, stops, lane changes, exit) and their kinematics.
- :mod:`.channel`: the radio channel (path loss, drifting exponent, shadowing, reception).
- :mod:`.truth`: the ground truth the evaluation compares the centre's output with.

numpy is used here, and nowhere else in ``ap_agent``: an AP box that only captures and
publishes never imports this package.
"""
