"""Command-line conventions shared by ``hcbf`` and the services' own parsers.

- :class:`ArgumentParser` / :class:`HelpFormatter`: plain-text help (reST markup such as
  double back-quotes is removed), every option shows its default, a sub-command without an
  explicit description gets its one-line help as description;
- :func:`add_log_level_argument` / :func:`configure_logging`: ``--log-level`` and the one
  place logging is configured;
- :class:`MissingExtra`, :func:`require_extra`, :func:`missing_extra`: the one-line message
  naming the optional extra to install when a module is not there (exit code 2).

Light on purpose (standard library only): ``hcbf --help`` imports it.
"""

from __future__ import annotations

import argparse
import importlib.util
import logging
import re
import sys
import textwrap

# --------------------------------------------------------------------------------------------
# help text

_RST = (
    (re.compile(r":[a-z]+:`~?([^`]+)`"), r"\1"),  # :func:`x`, :mod:`x`
    (re.compile(r"``([^`]+)``"), r"\1"),  # ``x``
    (re.compile(r"(?<![`\w])`([^`]+)`(?![`\w])"), r"\1"),  # `x`
    (re.compile(r"(?m)^\s*::\s*$\n?"), ""),  # a line holding only "::"
    (re.compile(r"(?m)(\S)::$"), r"\1:"),  # "for example::" -> "for example:"
)


def plain(text: str) -> str:
    """``text`` without reST markup (for terminal help)."""
    for pattern, repl in _RST:
        text = pattern.sub(repl, text)
    return text


def _shows_default(action: argparse.Action) -> bool:
    default = action.default
    if default is argparse.SUPPRESS or default is None or default is False or default == [] or default == "":
        return False
    return bool(action.option_strings) or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE)


class HelpFormatter(argparse.HelpFormatter):
    """Plain text; paragraphs are re-wrapped, indented blocks (examples) kept as they are;
    ``(default: X)`` appended to every option whose default is a value and whose help does not
    already names it ("default: ..."). Options without a default (None, off) say in their help what
    happens without them."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        out: list[str] = []
        for para in re.split(r"\n\s*\n", textwrap.dedent(plain(text)).strip("\n")):
            lines = para.splitlines()
            if all(line.startswith((" ", "\t")) for line in lines if line.strip()):
                out.append("\n".join(indent + line for line in lines))
            else:
                out.append(textwrap.fill(" ".join(line.strip() for line in lines), width,
                                         initial_indent=indent, subsequent_indent=indent))
        return "\n\n".join(out)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = plain(action.help or "")
        if _shows_default(action) and "default:" not in text and "%(default)" not in text:
            text += " (default: %(default)s)"
        return text


class _SubParsersAction(argparse._SubParsersAction):
    def add_parser(self, name: str, **kwargs):
        if "description" not in kwargs and kwargs.get("help"):
            text = str(kwargs["help"])
            kwargs["description"] = text[:1].upper() + text[1:] + ("" if text.endswith(".") else ".")
        return super().add_parser(name, **kwargs)


class ArgumentParser(argparse.ArgumentParser):
    """argparse with :class:`HelpFormatter`; sub-parsers are of the same class."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)
        self.register("action", "parsers", _SubParsersAction)


# --------------------------------------------------------------------------------------------
# logging

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


def add_log_level_argument(parser: argparse.ArgumentParser, default: str) -> None:
    """``--log-level LEVEL``. The parsed value is absent (not None) when not given, so a
    sub-parser never hides the value given to its parent; read it with
    ``getattr(args, "log_level", None)``."""
    parser.add_argument("--log-level", type=str.upper, choices=LOG_LEVELS, default=argparse.SUPPRESS,
                        metavar="LEVEL", help=f"DEBUG, INFO, WARNING or ERROR (default: {default})")


#: the project's own loggers (DEBUG applies to these only: numba and friends stay at INFO)
OWN_LOGGERS = ("hcbf", "shared", "services")


def configure_logging(level: str | None, *, default: str = "WARNING", name: str = "hcbf") -> int:
    """Configure logging once for this process: stderr, ``time name LEVEL message``, the root
    logger at ``level`` (``default`` when None) but DEBUG only for :data:`OWN_LOGGERS` (a
    library at DEBUG floods the terminal, e.g. numba's compiler). A second call, or a call in a
    host that already configured logging (pytest), changes nothing, like
    :func:`logging.basicConfig`. Returns the numeric level asked for."""
    text = (level or default).upper()
    if text not in LOG_LEVELS:
        raise ValueError(f"log level must be one of {', '.join(LOG_LEVELS)}, got {level!r}")
    numeric = getattr(logging, text)
    root = logging.getLogger()
    if root.handlers:
        return numeric
    logging.basicConfig(level=max(numeric, logging.INFO), format=f"%(asctime)s {name} %(levelname)s %(message)s",
                        stream=sys.stderr)
    if numeric < logging.INFO:
        for own in OWN_LOGGERS:
            logging.getLogger(own).setLevel(numeric)
    return numeric


# --------------------------------------------------------------------------------------------
# optional extras

#: top-level module -> the extra of pyproject.toml that installs it
EXTRAS: dict[str, str] = {
    "matplotlib": "eval",
    "franky": "fr3-franky",
    "pylibfranka": "fr3-libfranka",
    "mediapipe": "pose",
    "skimage": "pose",
}

#: top-level modules of the required dependencies (a missing one is a broken installation)
DEPENDENCIES = frozenset({
    "numpy", "msgpack", "pinocchio", "proxsuite", "zenoh", "rerun", "cv2", "yaml", "ruckig", "cryptography", "numba",
    "scipy",
})


class MissingExtra(ImportError):
    """An optional extra (or a dependency) is not installed; ``str()`` is one line that says
    what to install."""

    def __init__(self, module: str, extra: str | None = None, what: str = "") -> None:
        top = module.split(".")[0]
        self.module, self.extra = top, extra if extra is not None else EXTRAS.get(top)
        who = f"{what} needs" if what else "needs"
        if self.extra:
            text = (f"{who} the optional extra '{self.extra}' (Python module '{top}' is not installed); install it "
                    f"with: pip install 'hcbf[{self.extra}]' (in a checkout: bash scripts/setup-venv.sh {self.extra})")
        else:
            text = (f"{who} the Python module '{top}', a dependency of hcbf, which is not installed; reinstall: "
                    f"pip install hcbf (in a checkout: bash scripts/setup-venv.sh)")
        super().__init__(text, name=top)


def require_extra(extra: str, *modules: str, what: str = "") -> None:
    """Raise :class:`MissingExtra` unless every module can be imported (checked without
    importing them: cheap, so a long run fails at its start, not at its end)."""
    for module in modules:
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            raise MissingExtra(module, extra, what)


def missing_extra(exc: BaseException, what: str = "") -> MissingExtra | None:
    """The :class:`MissingExtra` for an import error of an extra or a dependency (the exception
    itself or its cause), None for any other error (a bug: let it show its traceback)."""
    seen = 0
    while exc is not None and seen < 5:
        if isinstance(exc, MissingExtra):
            return exc
        if isinstance(exc, ModuleNotFoundError) and exc.name:
            top = exc.name.split(".")[0]
            if top in EXTRAS or top in DEPENDENCIES:
                return MissingExtra(top, what=what)
        exc, seen = exc.__cause__, seen + 1
    return None


def exit_missing_extra(exc: BaseException, prog: str) -> int:
    """In an ``except`` block: print the one-line message for a missing extra (or dependency)
    and return exit code 2; re-raise any other error. An error that already says what to
    install (a robot backend's ``BackendUnavailable``) keeps its own text."""
    missing = missing_extra(exc)
    if missing is None:
        raise exc
    text = missing if isinstance(exc, ImportError) else exc
    print(f"{prog}: {text}", file=sys.stderr)
    return 2
