"""The command line's conventions: --version, plain help that shows defaults, one line for a
missing optional extra (exit code 2), a global --log-level."""

from __future__ import annotations

import argparse
import importlib.metadata
import logging

import pytest

import hcbf.commands.sim as sim_command
from hcbf.cli import build_parser, main
from hcbf.commands.services import SERVICES, service_class
from shared.cli_support import (
    MissingExtra,
    _shows_default,
    configure_logging,
    exit_missing_extra,
    missing_extra,
    plain,
    require_extra,
)


def _parsers():
    """(path, parser) for hcbf, every sub-command and the services' own parsers."""
    out = []

    def walk(p, path):
        out.append((path, p))
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sp in a.choices.items():
                    walk(sp, f"{path} {name}")

    walk(build_parser([]), "hcbf")
    for name in SERVICES:
        out.append((f"hcbf {name} (service)", service_class(name).build_parser()))
    from services.monitor.service import MonitorService

    out.append(("hcbf monitor (service)", MonitorService.build_parser()))
    return out


PARSERS = _parsers()


def test_version_is_the_installed_distribution(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out == f"hcbf {importlib.metadata.version('hcbf')}\n"


def test_plain_strips_rest_markup():
    assert plain("The ``hcbf`` command line.") == "The hcbf command line."
    assert plain("see :func:`shared.config.load_config` and `rerun out.rrd`") == (
        "see shared.config.load_config and rerun out.rrd")
    assert plain("for example::\n\n    hcbf up") == "for example:\n\n    hcbf up"


@pytest.mark.parametrize("path,parser", PARSERS, ids=[p for p, _ in PARSERS])
def test_help_is_plain_text_and_every_argument_says_what_it_does(path, parser):
    text = parser.format_help()
    for markup in ("``", ":func:", ":mod:", ":class:"):
        assert markup not in text, f"{path}: reST markup {markup!r} in the help"
    if parser.prog != "hcbf" and not path.endswith(("perception", "controller", "safety", "robot_bridge")):
        assert parser.description, f"{path}: no description"
    formatter = parser._get_formatter()
    for action in parser._actions:
        if isinstance(action, (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction)):
            continue
        name = "/".join(action.option_strings) or action.dest
        assert action.help and action.help != argparse.SUPPRESS, f"{path} {name}: no help"
        if _shows_default(action):
            assert "default:" in formatter._get_help_string(action), f"{path} {name}: default not shown"


def test_sim_has_a_description_and_its_options_show_their_defaults():
    text = " ".join(dict(PARSERS)["hcbf sim"].format_help().split())  # as read, not as wrapped
    assert "in this process" in text
    assert "(default: lexicographic)" in text and "(default: 0)" in text and "(default: hard)" in text
    assert "The hcbf command line." in dict(PARSERS)["hcbf"].format_help()


def test_a_missing_extra_is_one_line_and_exit_code_2(monkeypatch, capsys):
    monkeypatch.setitem(__import__("sys").modules, "matplotlib", None)  # as if the eval extra were absent
    assert main(["eval", "table3", "--seeds", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("hcbf eval: ") and "'eval'" in err and "pip install 'hcbf[eval]'" in err
    assert "bash scripts/setup-venv.sh eval" in err


def test_an_import_error_of_an_extra_inside_a_command_is_one_line(monkeypatch, capsys):
    def run(args):
        raise ModuleNotFoundError("No module named 'matplotlib'", name="matplotlib")

    monkeypatch.setattr(sim_command, "run", run)
    assert main(["sim"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hcbf sim: ") and "pip install 'hcbf[eval]'" in err and err.count("\n") == 1


def test_other_import_errors_keep_their_traceback(monkeypatch):
    def run(args):
        raise ModuleNotFoundError("No module named 'hcbf.nothing'", name="hcbf.nothing")

    monkeypatch.setattr(sim_command, "run", run)
    with pytest.raises(ModuleNotFoundError):
        main(["sim"])


def test_missing_extra_helpers():
    with pytest.raises(MissingExtra, match=r"pip install 'hcbf\[pose\]'"):
        require_extra("pose", "a_module_that_is_not_installed")
    require_extra("eval", "json")  # present: nothing
    # a robot backend's error that wraps the import error keeps its own text, exit code 2
    try:
        try:
            raise ModuleNotFoundError("No module named 'franky'", name="franky")
        except ImportError as inner:
            raise RuntimeError("backend 'franky' needs franky: pip install 'hcbf[fr3-franky]'") from inner
    except RuntimeError as exc:
        assert missing_extra(exc).extra == "fr3-franky"
        assert exit_missing_extra(exc, "hcbf robot_bridge") == 2
    assert missing_extra(ModuleNotFoundError("x", name="rerun")).extra is None  # a dependency
    assert "dependency of hcbf" in str(missing_extra(ModuleNotFoundError("x", name="rerun")))
    assert missing_extra(ValueError("no")) is None


def test_log_level_is_global_and_configures_logging_once(monkeypatch, capsys):
    calls = []
    monkeypatch.setattr("hcbf.cli.configure_logging", lambda level, **kw: calls.append((level, kw)))
    monkeypatch.setattr(sim_command, "run", lambda args: 0)
    assert main(["--log-level", "debug", "sim"]) == 0
    assert calls == [("DEBUG", {"default": "WARNING", "name": "hcbf"})]
    calls.clear()
    assert main(["sim"]) == 0
    assert calls == [(None, {"default": "WARNING", "name": "hcbf"})]
    with pytest.raises(SystemExit) as exc:
        main(["--log-level", "LOUD", "sim"])
    assert exc.value.code == 2 and "invalid choice" in capsys.readouterr().err


def test_log_level_is_handed_to_a_service(capsys):
    assert main(["--log-level", "WARNING", "safety", "--print-config"]) == 0
    assert "bus:" in capsys.readouterr().out


def test_configure_logging(monkeypatch):
    root = logging.getLogger()
    monkeypatch.setattr(root, "handlers", [])  # as in a fresh process (pytest has its own handlers)
    monkeypatch.setattr(root, "level", root.level)
    own = logging.getLogger("hcbf")
    monkeypatch.setattr(own, "level", own.level)
    assert configure_logging("DEBUG") == logging.DEBUG
    assert own.getEffectiveLevel() == logging.DEBUG
    assert logging.getLogger("numba.core").getEffectiveLevel() == logging.INFO  # no compiler dumps
    assert len(root.handlers) == 1
    configure_logging("ERROR")  # once: a second call changes nothing
    assert len(root.handlers) == 1 and own.getEffectiveLevel() == logging.DEBUG
    with pytest.raises(ValueError):
        configure_logging("LOUD")
