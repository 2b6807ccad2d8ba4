"""Observability tools of the command line: bus recordings, replay, risk reports, sim in rerun.

* :mod:`hcbf.observe.sim` -- the ``on_step`` callback of ``hcbf sim --rerun``;
* :mod:`hcbf.observe.record` -- ``hcbf record`` / ``hcbf replay`` (format: MCAP, ``shared.recording``);
* :mod:`hcbf.observe.report` -- ``hcbf report``: the risk summary of a recording.

The rerun logging itself is the monitor service's: :mod:`services.monitor.rerun_log`
(:class:`CellLogger`: entity paths, colours, decimation, batching) and
:mod:`services.monitor.dispatch` (bus samples -> logger calls, recording -> rrd); these modules
use it. Importing this package imports nothing heavy; each module imports rerun / zenoh /
pinocchio only as it needs them. See docs/observability.md.
"""
