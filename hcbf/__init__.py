"""hcbf: hierarchical control-barrier-function safety layer for a Franka Research 3.

The ``hcbf`` package holds the command line, the in-process closed-loop simulation and the
benchmarks. The math lives in ``services.*`` (pure objects) and ``shared.*`` (robot model,
wire contract, configuration)."""

from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _version

try:
    __version__ = _version("hcbf")  # one source: pyproject.toml, through the installed metadata
except PackageNotFoundError:  # pragma: no cover - running from a checkout that is not installed
    __version__ = "0+unknown"
