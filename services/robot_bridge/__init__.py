"""Robot bridge: drives the arm (simulated or FR3) with qdot_safe only and publishes its state.

``watchdog`` (command freshness + rate limiter, pure), ``backends`` (the arm interface, the
simulated FR3), ``config``, ``service`` (the wiring).
"""
