"""Observability: rerun pictures of a cell, bus recordings, replay and risk reports.

* :mod:`hcbf.observe.rerun_log` -- :class:`CellLogger`, the one rerun logging code (entity
  paths, colours, decimation, batching) used by the monitor service and ``hcbf sim --rerun``;
* :mod:`hcbf.observe.dispatch` -- bus samples -> logger calls (monitor worker, recording -> rrd);
* :mod:`hcbf.observe.sim` -- the ``on_step`` callback of ``hcbf sim --rerun``;
* :mod:`hcbf.observe.record` -- ``hcbf record`` / ``hcbf replay`` (format: MCAP, ``shared.recording``);
* :mod:`hcbf.observe.report` -- ``hcbf report``: the risk summary of a recording.

Importing this package imports nothing heavy; each module imports rerun / zenoh / pinocchio
only as it needs them. See docs/observability.md.
"""
