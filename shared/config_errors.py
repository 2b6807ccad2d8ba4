"""The error texts every hcbf configuration loader shares (services, scenarios, experiments).

Two things every loader gets wrong the same way if left alone:

* an unknown key must be an error naming its full path, with the closest known key as a
  suggestion (``difflib``): ``unknown key 'obstacles[0].motion.strat' (did you mean 'start'?)``;
* a YAML/JSON syntax error must name the file, line and column. PyYAML names a stream read from a
  ``str`` ``"<unicode string>"`` (``yaml.reader.Reader``), so ``str(exc)`` of ``safe_load(text)``
  never says which file it was; :func:`parse_error_text` builds the text from ``problem_mark``.

A third thing needs the document's positions after parsing: an error about a *value* should
name the line too (``scenario.yaml:12: ...``). :func:`parse_marked` returns, beside the data,
the 1-based line of every key path (``bus.lease_ms``, ``obstacles[0].radius``), read from the
node tree PyYAML composes before it constructs the data.

Used by ``shared.config`` (services), ``services.scenario`` and ``hcbf.eval.config``.
"""

from __future__ import annotations

import difflib
import json
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import yaml

__all__ = [
    "ConfigSyntaxError",
    "SectionError",
    "UnknownKeyError",
    "check_keys",
    "did_you_mean",
    "join_key",
    "parse_document",
    "parse_error_text",
    "parse_marked",
    "unknown_key_message",
]


def join_key(path: str, name: str) -> str:
    """``path.name`` (``name`` alone at the top level)."""
    return f"{path}.{name}" if path else name


def did_you_mean(name: str, known: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``known``, else the list of known keys."""
    known = [str(k) for k in known]
    hint = difflib.get_close_matches(str(name), known, n=1, cutoff=0.6)
    if hint:
        return f" (did you mean '{hint[0]}'?)"
    if known:
        return f" (known keys: {', '.join(known)})"
    return " (no keys are allowed here)"


def unknown_key_message(full: str, name: str, known: Iterable[str], *, what: str = "key", source: str = "") -> str:
    """``unknown <what> '<full>' [<source>] (did you mean '...'?)``."""
    where = f" {source}" if source else ""
    return f"unknown {what} '{full}'{where}{did_you_mean(name, known)}"


class UnknownKeyError(ValueError):
    """An unknown key; ``path`` is its full dotted path (``obstacles[0].motion.strat``)."""

    def __init__(self, path: str, message: str):
        super().__init__(message)
        self.path = path
        self.message = message

    def __str__(self) -> str:
        return self.message


class SectionError(ValueError):
    """A section as a whole is wrong (an unknown key in it, a value its builder rejects):
    ``section`` its name (``safety``), ``message`` the problem; ``str`` is ``section: message``.
    A caller that names the section itself takes ``message`` (never strips the text)."""

    def __init__(self, section: str, message: str):
        super().__init__(f"{section}: {message}")
        self.section = section
        self.message = message


def check_keys(
    mapping: Mapping[Any, Any],
    known: Iterable[str],
    path: str = "",
    *,
    what: str = "key",
    source: str = "",
    error: Callable[[str, str], Exception] = UnknownKeyError,
) -> None:
    """Raise ``error(full_path, message)`` for the first key of ``mapping`` not in ``known``."""
    known = list(known)
    for key in mapping:
        if not isinstance(key, str) or key not in known:
            full = join_key(path, str(key))
            raise error(full, unknown_key_message(full, str(key), known, what=what, source=source))


class ConfigSyntaxError(ValueError):
    """A YAML/JSON document that does not parse; ``line``/``column`` are 1-based (0 = unknown)."""

    def __init__(self, filename: str, message: str, line: int = 0, column: int = 0):
        self.filename, self.problem, self.line, self.column = filename, message, line, column
        where = filename + (f":{line}:{column}" if line else "")
        super().__init__(f"{where}: {message}")


def parse_error_text(exc: Exception, filename: str) -> ConfigSyntaxError:
    """A :class:`ConfigSyntaxError` naming ``filename`` and the position of a YAML/JSON error."""
    if isinstance(exc, json.JSONDecodeError):
        return ConfigSyntaxError(filename, exc.msg, exc.lineno, exc.colno)
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None)
    if problem is None:  # not a MarkedYAMLError (e.g. a reader error): keep yaml's own text
        return ConfigSyntaxError(filename, str(exc).replace('"<unicode string>"', filename))
    context, context_mark = getattr(exc, "context", None), getattr(exc, "context_mark", None)
    if context:
        at = f" at line {context_mark.line + 1}, column {context_mark.column + 1}" if context_mark else ""
        problem = f"{problem} ({context}{at})"
    if mark is None:
        return ConfigSyntaxError(filename, problem)
    return ConfigSyntaxError(filename, problem, mark.line + 1, mark.column + 1)


def parse_document(text: str, filename: str) -> Any:
    """``text`` parsed as JSON (``*.json``) or YAML; syntax errors name ``filename``, line, column."""
    try:
        if str(filename).lower().endswith(".json"):
            return json.loads(text)
        return yaml.safe_load(text)
    except (yaml.YAMLError, json.JSONDecodeError) as exc:
        raise parse_error_text(exc, str(filename)) from None


def _marks(node: yaml.Node, loader: yaml.SafeLoader, path: str, out: dict[str, int]) -> None:
    """Record the line of every key / item under ``node`` (paths as the config loaders name them)."""
    if isinstance(node, yaml.MappingNode):
        for key_node, value_node in node.value:
            try:
                key = loader.construct_object(key_node, deep=True)
            except yaml.YAMLError:
                continue
            sub = join_key(path, str(key))
            out.setdefault(sub, key_node.start_mark.line + 1)
            _marks(value_node, loader, sub, out)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            sub = f"{path}[{i}]"
            out.setdefault(sub, item.start_mark.line + 1)
            _marks(item, loader, sub, out)


def parse_marked(text: str, filename: str) -> tuple[Any, dict[str, int]]:
    """:func:`parse_document`, plus the 1-based line of each key path (none for JSON)."""
    if str(filename).lower().endswith(".json"):
        return parse_document(text, filename), {}
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None, {}
        data = loader.construct_document(node)
        marks: dict[str, int] = {}
        _marks(node, loader, "", marks)
        return data, marks
    except yaml.YAMLError as exc:
        raise parse_error_text(exc, str(filename)) from None
    finally:
        loader.dispose()
