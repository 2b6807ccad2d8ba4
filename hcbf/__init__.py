"""hcbf: hierarchical control-barrier-function safety layer for a Franka Research 3.

The ``hcbf`` package holds the command line, the in-process closed-loop simulation and the
benchmarks. The math lives in ``services.*`` (pure objects) and ``shared.*`` (robot model,
wire contract, configuration)."""

__version__ = "0.1.0"
