"""Typed configuration for every hcbf service.

A service describes its configuration as (nested) dataclasses and calls::

    cfg = load_config(SafetyServiceConfig, path=args.config, overrides=args.set)

Layers, later wins (see ``docs/config.md``):

1. the dataclass defaults;
2. a YAML or JSON file (``path``);
3. environment variables ``HCBF_<FIELD>`` / ``HCBF_<SECTION>__<FIELD>`` (names are
   case-insensitive, values are parsed as YAML, e.g. ``HCBF_BUS__CONNECT='["tcp/10.0.0.1:7447"]'``);
4. command-line overrides ``--set section.field=value`` (value parsed as YAML).

Everything is checked at start-up: unknown keys are errors that name the full dotted path and
suggest the closest existing key, values are checked (and, where lossless, coerced) against the
field's type, then against the range declared beside the field (``shared.config_fields.bounded``),
and every dataclass's optional ``validate(self)`` is called (children first); a ``ValueError``
raised there is re-raised as :class:`ConfigError` naming the field. Every error starts with where
the value came from: the file and line of the key (from the YAML node marks), the ``--set`` item
or the environment variable.

Scenarios (``services.scenario``) and the experiment config (``hcbf.eval.config``) use the same
loader with a mapping they read themselves (``data=``) and ``noun="key"``.

Supported field types: ``int``, ``float``, ``bool``, ``str``, ``list[T]``, ``tuple[T, ...]``,
``dict`` / ``dict[str, T]``, ``Optional[T]`` / ``T | None``, ``Literal[...]``, ``Any`` and
nested dataclasses (also ``Optional[Dataclass]``).

This module also defines :class:`BusConfig`, the Zenoh section shared by all services
(consumed by :mod:`shared.bus`).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar, Union

import yaml

from shared.config_errors import ConfigSyntaxError, parse_marked, unknown_key_message
from shared.config_fields import bounded, field_problem

__all__ = [
    "BusConfig",
    "ConfigError",
    "UnknownConfigKeyError",
    "add_config_arguments",
    "config_from_args",
    "config_to_dict",
    "dump_config",
    "load_config",
    "read_config_file",
]

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration problem; ``field`` is the full dotted path of the offending key, ``where``
    the place its value came from (``x.yaml:12``, ``--set a.b=1``, ``environment variable ...``;
    empty if unknown or a default), printed first."""

    def __init__(self, field: str, message: str, where: str = ""):
        self.field = field
        self.message = message
        self.where = where
        super().__init__(field, message)

    def __str__(self) -> str:
        text = self.message
        if self.field and f"'{self.field}'" not in text:
            text = f"config key '{self.field}': {text}"
        return f"{self.where}: {text}" if self.where else text


# --------------------------------------------------------------------------------------------
# Shared sections

# One key-expression chunk; the same rule as ``shared.wire.keys`` applies to cell names.
_KEY_CHUNK = re.compile(r"[A-Za-z0-9_-]{1,64}")


@dataclass
class BusConfig:
    """How a service joins the Zenoh network (see ``shared.bus``)."""

    #: "client" talks to the router(s) in ``connect``; "peer" also talks to other peers directly.
    mode: Literal["client", "peer"] = "client"
    #: Endpoints to connect to, e.g. ``tcp/127.0.0.1:7447``.
    connect: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    #: Endpoints to listen on (peers only, usually empty for clients).
    listen: list[str] = field(default_factory=list)
    #: Work-cell name; the first chunk under ``hcbf/`` of every key.
    cell: str = "cell0"
    #: Transport lease: a peer that stops sending keep-alives (hung, cable cut) is dropped and
    #: its liveliness tokens disappear after this long. Zenoh's default is 10 s.
    lease_ms: int = bounded(1000, ge=100, le=600_000, unit="ms")
    #: How long ``Bus()`` waits for the first connection; -1 waits forever (Zenoh's client
    #: default is to fail at once when no router is reachable).
    connect_timeout_ms: int = bounded(-1, ge=-1, unit="ms", note="(-1 = forever)")
    #: Upper bound of the back-off between reconnection attempts after a router is lost
    #: (Zenoh's ``connect/retry/period_max_ms``, default 4000).
    reconnect_max_ms: int = bounded(1000, ge=10, le=600_000, unit="ms")
    #: Certificate directory (``hcbf certs init``): TLS with mutual authentication, the
    #: session's identity proven by ``<certs>/<identity>.pem``. Empty: plain TCP (insecure).
    certs: str = ""
    #: The certificate (common name) this session uses; empty = the program's own identity
    #: (the service name, ``monitor`` for observers...). See ``shared.security.identities``.
    identity: str = ""
    #: A Zenoh JSON5 config file loaded first; the keys above are applied on top of it. Use it
    #: for anything else Zenoh offers (buffers, QoS overrides, TLS options...).
    zenoh_config: str = ""
    #: Keys (relative to ``hcbf/<cell>/``) published with Zenoh's ``real_time`` priority.
    realtime: list[str] = field(default_factory=lambda: ["safety/qdot_safe", "robot/state"])
    #: Keys (relative to ``hcbf/<cell>/``) sent express (no batching). Off by default: measured
    #: under a 2 kHz body-part flood, express qdot_safe lost commands (DROP + one message per
    #: batch fills the 2-batch queue); without it none were lost (tests/integration/test_security.py).
    express: list[str] = field(default_factory=list)

    @property
    def secure(self) -> bool:
        return bool(self.certs)

    def validate(self) -> None:
        problem = field_problem(self)  # also for a BusConfig built by hand (shared.bus)
        if problem is not None:
            raise ConfigError(*problem)
        if self.mode == "client" and not self.connect:
            raise ConfigError("connect", "a client needs at least one endpoint to connect to")
        if self.mode == "client" and self.listen:
            raise ConfigError("listen", "only peers listen: set mode to 'peer' or clear listen")
        if self.mode == "peer" and not (self.connect or self.listen):
            raise ConfigError("connect", "a peer needs an endpoint to connect to or listen on")
        for name in ("connect", "listen"):
            for endpoint in getattr(self, name):
                proto, sep, addr = endpoint.partition("/")
                if not sep or not proto or not addr:
                    raise ConfigError(
                        name, f"endpoint {endpoint!r} is not of the form '<proto>/<address>'"
                    )
        if not _KEY_CHUNK.fullmatch(self.cell):
            raise ConfigError(
                "cell", f"must be 1-64 characters from [A-Za-z0-9_-], got {self.cell!r}"
            )
        # Nothing half-secured: with certificates every link is TLS, without them none is.
        secure_protos = ("tls", "quic")
        for name in ("connect", "listen"):
            for endpoint in getattr(self, name):
                proto = endpoint.partition("/")[0]
                if self.certs and proto not in secure_protos:
                    raise ConfigError(
                        name, f"endpoint {endpoint!r} is not TLS but certs is set: use tls/<host>:<port>"
                    )
                if not self.certs and proto in secure_protos:
                    raise ConfigError(
                        "certs", f"endpoint {endpoint!r} needs certificates: set certs to a directory "
                        "made by `hcbf certs init`"
                    )
        if self.identity:
            from shared.security.identities import IDENTITIES

            if self.identity not in IDENTITIES:
                raise ConfigError("identity", f"unknown identity {self.identity!r}; one of {', '.join(IDENTITIES)}")
        for name in ("realtime", "express"):
            for key in getattr(self, name):
                if not key or key.startswith("/") or "**" in key:
                    raise ConfigError(name, f"{key!r} must be a key relative to hcbf/<cell>/, e.g. safety/qdot_safe")


# --------------------------------------------------------------------------------------------
# Loading


class _Text(str):
    """A value given as text (environment / --set): parsed as YAML unless the target is str."""


class _Partial(dict):
    """Checked values for some fields of a dataclass (a nested section)."""


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


_HINTS_CACHE: dict[type, dict[str, Any]] = {}


def _fields(cls: type) -> dict[str, Any]:
    """Init fields of a dataclass with their resolved types."""
    if cls not in _HINTS_CACHE:
        hints = typing.get_type_hints(cls, include_extras=False)
        _HINTS_CACHE[cls] = {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.init}
    return _HINTS_CACHE[cls]


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is type(None):
        return "null"
    if tp is Any:
        return "any"
    if origin is Literal:
        return " | ".join(repr(a) for a in args)
    if origin in (Union, types.UnionType):
        return " | ".join(_type_name(a) for a in args)
    if _is_dataclass_type(tp):
        return f"mapping ({tp.__name__})"
    if origin is not None:
        name = getattr(origin, "__name__", str(origin))
        return f"{name}[{', '.join('...' if a is Ellipsis else _type_name(a) for a in args)}]"
    return getattr(tp, "__name__", str(tp))


def _describe(value: Any) -> str:
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{type(value).__name__} {text}"


@dataclass(frozen=True)
class _Where:
    """Where a layer's values come from: ``name`` (a file, ``--set k=v``...), and for a file the
    line of each key path."""

    name: str
    lines: Mapping[str, int] = field(default_factory=dict)
    #: How errors call a key: "config key" (services) or "key" (scenarios, experiments).
    noun: str = "config key"

    def at(self, path: str) -> str:
        """``name:line`` of ``path`` (or of its closest enclosing key), else ``name``."""
        while path:
            if path in self.lines:
                return f"{self.name}:{self.lines[path]}"
            path = _parent(path)
        return self.name


def _parent(path: str) -> str:
    """``a.b[0].c`` -> ``a.b[0]`` -> ``a.b`` -> ``a`` -> ``""``."""
    last = path.rpartition(".")[2]
    return path.rpartition("[")[0] if "[" in last else path.rpartition(".")[0]


class UnknownConfigKeyError(ConfigError):
    """An unknown key ``name`` in the section at ``parent`` (``""``: the top level), beside the
    ``known`` ones; ``field`` is its full path. A loader that words it differently (``hcbf.eval``:
    "unknown section") rebuilds the message from these, never from the text."""

    def __init__(self, parent: str, name: str, known: Sequence[str], noun: str = "key", where: str = ""):
        full = _join(parent, name)
        super().__init__(full, unknown_key_message(full, name, known, what=noun), where)
        self.parent = parent
        self.name = name
        self.known = tuple(known)


def _unknown_key(path: str, name: str, known: Sequence[str], source: _Where) -> ConfigError:
    return UnknownConfigKeyError(path, name, known, source.noun, source.at(_join(path, name)))


def _parse_text(text: str) -> Any:
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return str(text)


class _Mismatch(Exception):
    pass


def _coerce(value: Any, tp: Any, path: str, source: _Where) -> Any:
    """Check ``value`` against ``tp``; returns the value to store (a ``_Partial`` for sections)."""
    raw_text: str | None = str(value) if isinstance(value, _Text) else None
    if raw_text is not None:
        value = _parse_text(raw_text)
    try:
        return _coerce_parsed(value, tp, path, source, raw_text)
    except _Mismatch:
        shown = raw_text if raw_text is not None else value
        raise ConfigError(
            path, f"{source.noun} '{path}' expects {_type_name(tp)}, got {_describe(shown)}", source.at(path)
        ) from None


def _coerce_parsed(value: Any, tp: Any, path: str, source: _Where, raw: str | None) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)

    if tp is Any:
        return value
    if tp is type(None):
        if value is None:
            return None
        raise _Mismatch
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        members = [a for a in args if a is not type(None)]
        errors: list[ConfigError] = []
        for member in members:
            try:
                return _coerce_parsed(value, member, path, source, raw)
            except _Mismatch:
                continue
            except ConfigError as exc:  # a deeper problem inside a matching container
                errors.append(exc)
        if len(members) == 1 and errors:
            raise errors[0]
        raise _Mismatch
    if origin is Literal:
        for choice in args:
            if type(choice) is type(value) and choice == value:
                return choice
        if raw is not None:  # e.g. Literal["1", "2"] given as text
            for choice in args:
                if isinstance(choice, str) and choice == raw:
                    return choice
        raise _Mismatch
    if _is_dataclass_type(tp):
        if value is None:  # an empty section ("bus:" with everything commented out)
            value = {}
        if not isinstance(value, Mapping):
            raise _Mismatch
        return _check_section(tp, value, path, source)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise _Mismatch
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise _Mismatch
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):  # YAML 1.1 reads "1e-3" as a string
            try:
                return float(value)
            except ValueError:
                raise _Mismatch from None
        raise _Mismatch
    if tp is str:
        if isinstance(value, str):
            return value
        if raw is not None:
            # Text given for a string field is that string: HCBF_CELL=007 is "007" (not the
            # int 7) and "-" is "-" (not the YAML list [null]).
            return raw
        raise _Mismatch
    if origin in (list, tuple, Sequence) or tp in (list, tuple):
        if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
            if raw is not None and not raw.strip():
                value = []  # HCBF_BUS__LISTEN= (empty) is an empty list
            elif raw is not None and value is not None and not isinstance(value, Mapping):
                value = [raw if isinstance(value, str) else value]  # a single item
            else:
                raise _Mismatch
        if origin is tuple and args and not (len(args) == 2 and args[1] is Ellipsis):
            if len(value) != len(args):
                raise _Mismatch
            return tuple(
                _item(v, a, f"{path}[{i}]", source) for i, (v, a) in enumerate(zip(value, args))
            )
        item_tp = args[0] if args else Any
        items = [_item(v, item_tp, f"{path}[{i}]", source) for i, v in enumerate(value)]
        return tuple(items) if (origin is tuple or tp is tuple) else items
    if origin in (dict, Mapping) or tp is dict:
        if not isinstance(value, Mapping):
            raise _Mismatch
        key_tp, val_tp = args if args else (Any, Any)
        out = {}
        for k, v in value.items():
            k2 = _coerce(k, key_tp, f"{path}.{k}", source)
            out[k2] = _item(v, val_tp, _join(path, str(k)), source)
        return out
    if isinstance(tp, type):
        if isinstance(value, tp):
            return value
        raise _Mismatch
    raise ConfigError(path, f"{source.noun} '{path}' has an unsupported type {tp!r}")


def _item(value: Any, tp: Any, path: str, source: _Where) -> Any:
    """A container element: sections inside lists/dicts are built right away."""
    out = _coerce(value, tp, path, source)
    if isinstance(out, _Partial):
        try:
            return _build(_section_type(tp), out, path, noun=source.noun)
        except ConfigError as exc:
            exc.where = exc.where or source.at(exc.field)
            raise
    return out


def _check_section(cls: type, values: Mapping[str, Any], path: str, source: _Where) -> _Partial:
    known = _fields(cls)
    out = _Partial()
    for name, value in values.items():
        if not isinstance(name, str) or name not in known:
            raise _unknown_key(path, str(name), list(known), source)
        out[name] = _coerce(value, known[name], _join(path, name), source)
    return out


def _merge(into: dict, new: Mapping) -> None:
    for k, v in new.items():
        if isinstance(v, _Partial) and isinstance(into.get(k), _Partial):
            _merge(into[k], v)
        else:
            into[k] = v


def _default_of(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _build(cls: type, values: Mapping[str, Any], path: str, base: Any = None, noun: str = "config key") -> Any:
    """Instantiate ``cls`` from checked ``values`` on top of ``base`` (or the defaults)."""
    kwargs: dict[str, Any] = {}
    hints = _fields(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        fpath = _join(path, f.name)
        if f.name in values:
            value = values[f.name]
            if isinstance(value, _Partial):
                if base is not None:
                    sub_base = getattr(base, f.name)
                else:
                    sub_base = _default_of(f)
                sub_cls = type(sub_base) if _is_dataclass_type(type(sub_base)) else None
                if sub_cls is None:  # no default (or None default): build from the section type
                    sub_cls = _section_type(hints[f.name])
                    sub_base = None
                kwargs[f.name] = _build(sub_cls, value, fpath, sub_base, noun)
            else:
                kwargs[f.name] = value
        elif base is not None:
            kwargs[f.name] = getattr(base, f.name)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(fpath, f"missing required {noun} '{fpath}'")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:  # e.g. raised by __post_init__
        raise ConfigError(path, f"invalid config section '{path or cls.__name__}': {exc}") from exc


def _section_type(tp: Any) -> type:
    if _is_dataclass_type(tp):
        return tp
    for a in typing.get_args(tp):
        if _is_dataclass_type(a):
            return a
    raise TypeError(f"{tp!r} is not a dataclass section")


class _Origins(dict):
    """Key path -> where its value came from (``x.yaml:12``, ``--set ...``), later layers winning."""

    def record(self, data: Any, path: str, source: _Where) -> None:
        if path:
            for key in [k for k in self if k == path or k.startswith((path + ".", path + "["))]:
                del self[key]  # a later layer replaced this part
            self[path] = source.at(path)
        if isinstance(data, Mapping):
            for k, v in data.items():
                self.record(v, _join(path, str(k)), source)
        elif isinstance(data, (list, tuple)) and path:
            for i, v in enumerate(data):
                self.record(v, f"{path}[{i}]", source)

    def of(self, path: str) -> str:
        """Where ``path`` (or the closest enclosing key that was set) came from; "" = a default."""
        probe = path
        while probe:
            if probe in self:
                return self[probe]
            probe = _parent(probe)
        # a section-level problem: the first key set inside it
        inside = [v for k, v in self.items() if not path or k.startswith((path + ".", path + "["))]
        return inside[0] if inside else ""


def _value_noun(noun: str) -> str:
    """"config key" -> "config value", "key" -> "value"."""
    return noun.removesuffix("key") + "value"


def _validate(obj: Any, path: str, origins: _Origins, noun: str = "config key") -> None:
    """Check the declared bounds, then call ``validate()``, on every nested dataclass, children first."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        fpath = _join(path, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            _validate(value, fpath, origins, noun)
        elif isinstance(value, (list, tuple)):
            for i, item in enumerate(value):
                if dataclasses.is_dataclass(item) and not isinstance(item, type):
                    _validate(item, f"{fpath}[{i}]", origins, noun)
        elif isinstance(value, Mapping):
            for k, item in value.items():
                if dataclasses.is_dataclass(item) and not isinstance(item, type):
                    _validate(item, _join(fpath, str(k)), origins, noun)
    problem = field_problem(obj)
    if problem is not None:
        name, text = problem
        full = _join(path, name)
        raise ConfigError(full, f"invalid {_value_noun(noun)} for '{full}': {text}", origins.of(full))
    check = getattr(obj, "validate", None)
    if not callable(check):
        return
    try:
        check()
    except ConfigError as exc:
        full = _join(path, exc.field) if exc.field else path
        text = exc.message if f"'{full}'" in exc.message else f"invalid {_value_noun(noun)} for '{full}': {exc.message}"
        raise ConfigError(full, text, exc.where or origins.of(full)) from exc
    except ValueError as exc:
        where = path or type(obj).__name__
        raise ConfigError(path, f"invalid config section '{where}': {exc}", origins.of(path)) from exc


def read_config_file(path: str | os.PathLike) -> tuple[Mapping[str, Any], dict[str, int]]:
    """The mapping in the YAML/JSON file ``path`` and the line of each key path (YAML only)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError("", f"cannot read config file {str(p)!r}: {exc.strerror or exc}") from exc
    try:
        data, lines = parse_marked(text, str(p))
    except ConfigSyntaxError as exc:
        raise ConfigError("", f"cannot parse config file {exc}") from exc
    if data is None:
        return {}, {}
    if not isinstance(data, Mapping):
        raise ConfigError("", f"config file {str(p)!r} must contain a mapping at the top level")
    return data, lines


def _lookup(fields: Mapping[str, Any], name: str) -> str | None:
    lowered = name.lower()
    for candidate in fields:
        if candidate.lower() == lowered:
            return candidate
    return None


def _env_layer(cls: type, env: Mapping[str, str], prefix: str) -> list[tuple[dict, _Where]]:
    """Environment variables as (nested dict, source) pairs, least specific first.

    A variable whose first segment is not a top-level field is ignored (it belongs to another
    service sharing the environment, e.g. ``HCBF_SAFETY__GAMMA`` seen by the controller);
    an unknown key *inside* a known section is an error (a typo such as ``HCBF_BUS__CONECT``).
    """
    found: list[tuple[int, str, dict, _Where]] = []
    top = _fields(cls)
    plen = len(prefix)
    for var in sorted(env):
        if len(var) <= plen or var[:plen].upper() != prefix.upper():
            continue
        parts = var[plen:].split("__")
        source = _Where(f"environment variable {var}")
        first = _lookup(top, parts[0])
        if first is None:
            continue
        names = [first]
        section, tp, path = cls, top[first], first
        for part in parts[1:]:
            try:
                section = _section_type(tp)
            except TypeError:
                raise ConfigError(path, f"config key '{path}' is not a section", source.name) from None
            sub = _fields(section)
            name = _lookup(sub, part)
            if name is None:
                raise _unknown_key(path, part.lower(), list(sub), source)
            names.append(name)
            tp, path = sub[name], _join(path, name)
        nested: dict = {names[-1]: _Text(env[var])}
        for name in reversed(names[:-1]):
            nested = {name: nested}
        found.append((len(names), var, nested, source))
    found.sort(key=lambda item: (item[0], item[1]))
    return [(nested, source) for _, _, nested, source in found]


def _override_layer(overrides: Sequence[str], noun: str) -> list[tuple[dict, _Where]]:
    out = []
    for item in overrides:
        key, sep, value = item.partition("=")
        key = key.strip()
        source = _Where(f"--set {item}", noun=noun)
        if not sep or not key or any(not part for part in key.split(".")):
            raise ConfigError(key, f"bad override {item!r}: expected --set section.field=value")
        nested: dict = {}
        cursor = nested
        parts = key.split(".")
        for part in parts[:-1]:
            cursor[part] = {}
            cursor = cursor[part]
        cursor[parts[-1]] = _Text(value)
        out.append((nested, source))
    return out


def load_config(
    cls: type[T],
    path: str | os.PathLike | None = None,
    overrides: Sequence[str] = (),
    env: Mapping[str, str] | None = None,
    env_prefix: str = "HCBF_",
    *,
    data: Mapping[str, Any] | None = None,
    data_name: str = "",
    data_lines: Mapping[str, int] | None = None,
    noun: str = "config key",
) -> T:
    """Build a ``cls`` instance from defaults < file < environment < ``--set`` overrides.

    ``env`` defaults to ``os.environ``; pass ``{}`` (or ``env_prefix=""``) to ignore the
    environment. ``data`` is a mapping already read (a built-in scenario, a file read by the
    caller), in place of or before ``path``; ``data_name`` / ``data_lines`` say where it came
    from. ``noun`` is how messages call a key ("config key" for services, "key" for scenarios).
    Raises :class:`ConfigError` (a ``ValueError``) naming the dotted key and where its value
    came from on any problem.
    """
    if not _is_dataclass_type(cls):
        raise TypeError(f"load_config needs a dataclass type, got {cls!r}")
    env = os.environ if env is None else env
    layers: list[tuple[Mapping, _Where]] = []
    if data is not None:
        layers.append((data, _Where(data_name, data_lines or {}, noun)))
    if path is not None:
        file_data, lines = read_config_file(path)
        layers.append((file_data, _Where(os.fspath(path), lines, noun)))
    if env_prefix:
        layers.extend(_env_layer(cls, env, env_prefix))
    layers.extend(_override_layer(overrides, noun))

    values: dict = {}
    origins = _Origins()
    for layer, source in layers:
        _merge(values, _check_section(cls, layer, "", source))
        origins.record(layer, "", source)
    try:
        cfg = _build(cls, values, "", noun=noun)
    except ConfigError as exc:
        exc.where = exc.where or origins.of(exc.field)
        raise
    _validate(cfg, "", origins, noun)
    return cfg


# --------------------------------------------------------------------------------------------
# Printing


def config_to_dict(cfg: Any) -> Any:
    """Plain dicts / lists / scalars (tuples become lists), suitable for YAML or JSON."""
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        return {f.name: config_to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, Mapping):
        return {k: config_to_dict(v) for k, v in cfg.items()}
    if isinstance(cfg, (list, tuple)):
        return [config_to_dict(v) for v in cfg]
    return cfg


def dump_config(cfg: Any) -> str:
    """The effective configuration as YAML (loadable again with :func:`load_config`)."""
    return yaml.safe_dump(config_to_dict(cfg), sort_keys=False, default_flow_style=False)


# --------------------------------------------------------------------------------------------
# argparse glue


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--config PATH``, repeated ``--set KEY=VALUE`` and ``--print-config``."""
    parser.add_argument("--config", metavar="PATH", default=None, help="YAML/JSON config file")
    parser.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        dest="set",
        help="override one config key, e.g. --set bus.connect='[\"tcp/10.0.0.1:7447\"]' "
        "(repeatable; value parsed as YAML)",
    )
    parser.add_argument(
        "--print-config", action="store_true", help="print the effective config and exit"
    )


def config_from_args(cls: type[T], args: argparse.Namespace, **kwargs: Any) -> T:
    """``load_config`` fed from the arguments added by :func:`add_config_arguments`."""
    return load_config(
        cls, path=getattr(args, "config", None), overrides=getattr(args, "set", None) or (), **kwargs
    )
