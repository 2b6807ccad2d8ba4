"""docker-compose.yml, Dockerfile and .dockerignore against the code they deploy.

There is no Docker engine here, so nothing is started; instead every part of the compose file
that refers to the code is checked against the code:

* ``docker-compose config -q`` accepts the file, with each profile (Debian's docker-compose
  1.29 validates offline; skipped when the binary is absent);
* every project service's ``command`` is a registered ``hcbf`` sub-command whose module
  imports, and ``hcbf <command> --print-config`` exits 0 with that service's compose
  environment applied (so the environment loads and every value arrives);
* every ``HCBF_*`` key of a service is a field of the config class of the service it runs
  (the loader itself ignores unknown *top-level* keys, so that is asserted separately, with
  misspelt keys as negative controls);
* the router image is the version of the installed eclipse-zenoh package;
* each healthcheck is ``hcbf health`` for the right service, cell and router;
* the Dockerfile copies every package setuptools installs.

Service modules are written in parallel: a check that needs one that does not exist yet is
skipped, saying which module is missing.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import importlib
import importlib.metadata
import os
import re
import shlex
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest
import yaml

from hcbf import cli
from hcbf.commands import health
from hcbf.commands.services import SERVICES, service_class
from shared.config import BusConfig, ConfigError, load_config
from shared.wire.keys import Keys

pytestmark = pytest.mark.timeout(120)

REPO = Path(__file__).resolve().parents[2]
COMPOSE_FILE = REPO / "docker-compose.yml"
DOCKERFILE = REPO / "Dockerfile"
DOCKERIGNORE = REPO / ".dockerignore"
DEPLOY_DOC = REPO / "docs" / "deploy.md"

PROFILES = ([], ["gpu"], ["fr3"], ["gpu", "fr3"])
#: Profile variants and the default service each replaces (same sub-command, same token).
VARIANTS = {"perception_gpu": ("gpu", "perception"), "robot_bridge_fr3": ("fr3", "robot_bridge")}
ENV_PREFIX = "HCBF_"


# --------------------------------------------------------------------------------------------
# Reading the compose file the way compose does (interpolation of ${VAR:-default})

_VAR = re.compile(
    r"\$\$|\$\{(?P<braced>[A-Za-z_][A-Za-z0-9_]*)(?:(?P<op>:?[-?])(?P<arg>[^}]*))?\}"
    r"|\$(?P<bare>[A-Za-z_][A-Za-z0-9_]*)"
)


def interpolate(value: Any, env: dict[str, str]) -> Any:
    """Compose variable substitution on every string of ``value``."""
    if isinstance(value, dict):
        return {k: interpolate(v, env) for k, v in value.items()}
    if isinstance(value, list):
        return [interpolate(v, env) for v in value]
    if not isinstance(value, str):
        return value

    def sub(m: re.Match) -> str:
        if m.group(0) == "$$":
            return "$"
        name = m.group("braced") or m.group("bare")
        op, arg = m.group("op"), m.group("arg")
        have = env.get(name)
        unset = have is None or (have == "" and op is not None and op.startswith(":"))
        if op in (":-", "-"):
            return arg if unset else have
        if op in (":?", "?"):
            if unset:
                raise AssertionError(f"compose variable {name} is required: {arg}")
            return have
        return have or ""

    out = _VAR.sub(sub, value)
    assert "${" not in out, f"unsupported interpolation in {value!r}"
    return out


def compose(env: dict[str, str] | None = None) -> dict[str, Any]:
    """docker-compose.yml as compose sees it with ``env`` as the shell environment."""
    with COMPOSE_FILE.open(encoding="utf-8") as fh:
        raw = yaml.safe_load(fh)  # PyYAML resolves the `<<: *anchor` merge keys
    return interpolate(raw, env or {})


def services(env: dict[str, str] | None = None) -> dict[str, dict[str, Any]]:
    return compose(env)["services"]


def project_services() -> list[str]:
    """Services running the project image (everything except the Zenoh router)."""
    return sorted(name for name, svc in services().items() if "build" in svc)


def environment(svc: dict[str, Any]) -> dict[str, str]:
    env = svc.get("environment") or {}
    if isinstance(env, list):  # the ["KEY=value", ...] form
        env = dict(item.split("=", 1) for item in env)
    return {str(k): "" if v is None else str(v) for k, v in env.items()}


def command_of(svc: dict[str, Any]) -> list[str]:
    cmd = svc["command"]
    return shlex.split(cmd) if isinstance(cmd, str) else [str(c) for c in cmd]


def config_class_or_skip(command: str) -> type:
    """``service_class(command).config_class``; skip while that service module is not written."""
    module = SERVICES[command].split(":")[0]
    try:
        cls = service_class(command)
    except ModuleNotFoundError as exc:
        if exc.name and module.startswith(exc.name):
            pytest.skip(f"{module} does not exist yet (being written): {exc}")
        raise
    except AttributeError as exc:
        pytest.skip(f"{SERVICES[command]} is not defined yet (being written): {exc}")
    return cls


def env_key_problems(cls: type, env: dict[str, str]) -> list[str]:
    """HCBF_* keys whose first part is not a top-level field of ``cls``.

    ``load_config`` ignores those on purpose (services share one environment), so a typo such
    as ``HCBF_BAKEND`` would silently do nothing; a compose service must not set any.
    """
    fields = {f.name.lower() for f in dataclasses.fields(cls)}
    problems = []
    for key in env:
        if not key.upper().startswith(ENV_PREFIX):
            continue
        first = key[len(ENV_PREFIX):].split("__")[0].lower()
        if first not in fields:
            problems.append(f"{key}: {cls.__name__} has no field {first!r}")
    return problems


def clean_env() -> dict[str, str]:
    """This process's environment without HCBF_* / COMPOSE_* (they would leak into checks)."""
    return {
        k: v for k, v in os.environ.items() if not k.upper().startswith((ENV_PREFIX, "COMPOSE_"))
    }


# --------------------------------------------------------------------------------------------
# docker-compose config


def docker_compose() -> str:
    exe = shutil.which("docker-compose")
    if exe is None:
        pytest.skip(
            "the docker-compose binary is not installed (scripts/test.sh installs Debian's "
            "docker-compose package when run as root with apt-get; no Docker engine is needed)"
        )
    return exe


def run_compose(*args: str, profiles: list[str] = (), env: dict[str, str] | None = None):
    cmd = [docker_compose()]
    for p in profiles:
        cmd += ["--profile", p]
    cmd += ["-f", str(COMPOSE_FILE), *args]
    return subprocess.run(
        cmd, cwd=REPO, env={**clean_env(), **(env or {})}, capture_output=True, text=True, timeout=60
    )


@pytest.mark.parametrize("profiles", PROFILES, ids=lambda p: "+".join(p) or "default")
def test_docker_compose_config_is_valid(profiles):
    result = run_compose("config", "-q", profiles=profiles)
    assert result.returncode == 0, result.stderr
    assert "WARNING" not in result.stderr.upper(), result.stderr


def test_docker_compose_resolves_the_file_as_these_tests_do():
    """Our reading (PyYAML merge keys + interpolation) equals docker-compose's own."""
    env = {"HCBF_CELL": "cell7", "HCBF_ROUTER": "tcp/10.1.2.3:7447", "HCBF_ROUTER_BIND": "0.0.0.0"}
    result = run_compose("config", profiles=["gpu", "fr3"], env=env)
    assert result.returncode == 0, result.stderr
    theirs = yaml.safe_load(result.stdout)["services"]
    ours = services(env)
    assert set(ours) <= set(theirs)
    for name, svc in ours.items():
        assert environment(theirs[name]) == environment(svc), name
        assert command_of(theirs[name]) == command_of(svc), name
        assert (theirs[name].get("healthcheck") or {}).get("test") == (svc.get("healthcheck") or {}).get("test"), name
    # and the variables do arrive
    assert environment(ours["safety"])["HCBF_BUS__CELL"] == "cell7"
    assert yaml.safe_load(environment(ours["safety"])["HCBF_BUS__CONNECT"]) == ["tcp/10.1.2.3:7447"]
    assert any(str(p).startswith("0.0.0.0:7447") for p in _ports(theirs["router"]))


def _ports(svc: dict[str, Any]) -> list[str]:
    out = []
    for p in svc.get("ports", []):
        if isinstance(p, dict):  # long form in `docker-compose config` output
            out.append(f"{p.get('host_ip', '')}:{p.get('published')}:{p.get('target')}/{p.get('protocol', 'tcp')}")
        else:
            out.append(str(p))
    return out


# --------------------------------------------------------------------------------------------
# Structure: profiles, policies


def test_default_stack_and_profile_variants():
    svcs = services()
    default = {name for name, svc in svcs.items() if not svc.get("profiles")}
    assert default == {"router", *SERVICES}, "without a profile: the router and the four services"
    for variant, (profile, replaces) in VARIANTS.items():
        assert svcs[variant]["profiles"] == [profile]
        # A variant runs the same service (same sub-command, same liveliness token) as the one
        # it replaces; the docs say how to scale the default one to zero.
        assert command_of(svcs[variant])[0] == command_of(svcs[replaces])[0] == replaces
        assert f"--scale {replaces}=0" in COMPOSE_FILE.read_text(encoding="utf-8")
        assert f"--scale {replaces}=0" in DEPLOY_DOC.read_text(encoding="utf-8")


@pytest.mark.parametrize("name", project_services())
def test_service_runtime_policy(name):
    svc = services()[name]
    assert svc["build"] == "."
    expected_restart = "no" if name == "robot_bridge_fr3" else "unless-stopped"
    assert svc["restart"] == expected_restart
    assert svc["stop_signal"] == "SIGTERM"  # services close their bus on SIGTERM
    assert re.fullmatch(r"\d+s", svc["stop_grace_period"])
    assert "router" in svc["depends_on"]
    assert svc.get("init") is True


def test_robot_bridge_variants():
    svcs = services()
    assert environment(svcs["robot_bridge"])["HCBF_BACKEND"] == "sim"
    fr3 = svcs["robot_bridge_fr3"]
    assert environment(fr3)["HCBF_BACKEND"] in ("franky", "pylibfranka")
    assert environment(fr3)["HCBF_ROBOT_IP"]
    assert fr3["network_mode"] == "host"
    assert "SYS_NICE" in fr3["cap_add"]
    assert fr3["ulimits"]["rtprio"] == 99
    assert fr3["ulimits"]["memlock"] == {"soft": -1, "hard": -1}
    # On the host network the compose DNS name "router" does not resolve.
    assert all("router:" not in ep for ep in yaml.safe_load(environment(fr3)["HCBF_BUS__CONNECT"]))


def test_perception_gpu_variant_reserves_a_gpu():
    svc = services()["perception_gpu"]
    devices = svc["deploy"]["resources"]["reservations"]["devices"]
    assert devices == [{"driver": "nvidia", "count": 1, "capabilities": ["gpu"]}]


def test_router_is_the_zenoh_image_of_the_installed_package():
    router = services()["router"]
    version = importlib.metadata.version("eclipse-zenoh")
    assert router["image"] == f"eclipse/zenoh:{version}", (
        "pin the router image to the eclipse-zenoh version the services use"
    )
    assert router["restart"] == "unless-stopped"
    # listen endpoint, TLS and ACL come from the generated config (checked below)
    assert "--config=/etc/zenoh/hcbf-router.json5" in router["command"]
    assert any(p.endswith(":7447:7447/tcp") for p in _ports(router))
    # Published on the loopback address unless HCBF_ROUTER_BIND says otherwise.
    assert any(p.startswith("127.0.0.1:") for p in _ports(router))
    # The healthcheck asks the REST API on the port the router is told to serve it on.
    rest = next(a.split("=", 1)[1] for a in router["command"] if a.startswith("--rest-http-port="))
    assert rest.startswith("127.0.0.1:"), "keep the REST/admin API inside the container"
    assert any(f"http://{rest}/" in str(part) for part in router["healthcheck"]["test"])


# --------------------------------------------------------------------------------------------
# Commands, environment and healthchecks against the code


@pytest.mark.parametrize("name", project_services())
def test_command_is_a_registered_hcbf_subcommand(name):
    command = command_of(services()[name])
    sub = command[0]
    assert sub in cli.COMMANDS, f"{name}: {sub!r} is not an hcbf sub-command ({', '.join(cli.COMMANDS)})"
    module = importlib.import_module(cli.COMMANDS[sub])
    assert callable(module.register)
    args = cli.build_parser(command).parse_args(command)
    assert callable(args.func)
    assert sub in SERVICES, f"{name} runs {sub!r}, which is not one of the four services"


@pytest.mark.parametrize("name", project_services())
def test_environment_keys_are_config_fields(name):
    svc = services()[name]
    command = command_of(svc)[0]
    cls = config_class_or_skip(command).config_class
    env = environment(svc)
    assert any(k.startswith(ENV_PREFIX) for k in env)
    assert env_key_problems(cls, env) == []
    try:
        cfg = load_config(cls, env=env)
    except ConfigError as exc:
        if "not implemented yet" in str(exc):
            pytest.xfail(f"{name}: {exc}")
        raise
    assert cfg.bus.cell == env["HCBF_BUS__CELL"]
    assert cfg.bus.connect == yaml.safe_load(env["HCBF_BUS__CONNECT"])


def _print_config(argv: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, *argv, "--print-config"],
        cwd=REPO,
        env={**clean_env(), **env},
        capture_output=True,
        text=True,
        timeout=90,
    )


def _check_printed(name: str, result: subprocess.CompletedProcess, env: dict[str, str]) -> None:
    if result.returncode != 0 and "not implemented yet" in result.stderr:
        pytest.xfail(f"{name}: {result.stderr.strip()}")
    assert result.returncode == 0, result.stderr
    printed = yaml.safe_load(result.stdout)
    for key, text in env.items():
        value = printed
        for part in key[len(ENV_PREFIX):].lower().split("__"):
            value = value[part]
        expected = yaml.safe_load(text)
        assert value == expected or str(value) == text, f"{name}: {key}={text!r} gave {value!r}"


@pytest.mark.parametrize("name", project_services())
def test_print_config_with_the_compose_environment(name):
    """``python -m services.<command> --print-config`` in the container's environment."""
    svc = services()[name]
    command = command_of(svc)
    config_class_or_skip(command[0])
    env = environment(svc)
    _check_printed(name, _print_config(["-m", f"services.{command[0]}", *command[1:]], env), env)


@pytest.mark.parametrize("name", project_services())
def test_hcbf_print_config_with_the_compose_environment(name):
    """``hcbf <command> --print-config``: the container's own entry point with an option."""
    svc = services()[name]
    command = command_of(svc)
    config_class_or_skip(command[0])
    env = environment(svc)
    result = _print_config(["-m", "hcbf.cli", *command], env)
    _check_printed(name, result, env)


@pytest.mark.parametrize("name", project_services())
def test_healthcheck_is_hcbf_health_for_this_service(name):
    svc = services()[name]
    command = command_of(svc)[0]
    env = environment(svc)
    test = svc["healthcheck"]["test"]
    connect = yaml.safe_load(env["HCBF_BUS__CONNECT"])
    assert test == ["CMD", "hcbf", "health", "--service", command, "--connect", connect[0]]
    assert set(svc["healthcheck"]) >= {"interval", "timeout", "retries", "start_period"}

    # What the check will look at inside the container (cell from the container environment).
    argv = test[2:]
    args = cli.build_parser(argv).parse_args(argv)
    assert args.func is health.main
    probe = health.probe_config(args, env=env)
    assert probe.connect == connect
    assert probe.cell == env["HCBF_BUS__CELL"]
    assert probe.mode == "client" and probe.listen == []
    # hcbf health gives up before Docker kills it
    timeout_s = float(svc["healthcheck"]["timeout"].rstrip("s"))
    assert args.timeout < timeout_s

    cls = config_class_or_skip(command)
    assert cls.name == command, "the healthcheck looks for the token the service declares"
    # The service's own cell, read from the same environment (only the bus section: another
    # field may not validate yet, see the xfail above).
    cell = load_config(health._Probe, env=env).bus.cell
    assert health.target_key(args, probe) == Keys(cell).liveliness(cls.name)


# --------------------------------------------------------------------------------------------
# Negative controls: the checks above catch misspelt keys


@dataclasses.dataclass
class _Example:
    bus: BusConfig = dataclasses.field(default_factory=BusConfig)
    rate_hz: float = 100.0
    backend: str = "sim"


def test_misspelt_key_inside_a_section_is_a_config_error():
    with pytest.raises(ConfigError, match="did you mean 'connect'"):
        load_config(_Example, env={"HCBF_BUS__CONECT": '["tcp/router:7447"]'})


def test_misspelt_top_level_key_is_ignored_by_the_loader_but_caught_here():
    env = {"HCBF_BAKEND": "fr3", "HCBF_BUS__CELL": "cell0"}
    cfg = load_config(_Example, env=env)  # ignored on purpose: shared environments
    assert cfg.backend == "sim"
    assert env_key_problems(_Example, env) == ["HCBF_BAKEND: _Example has no field 'bakend'"]
    assert env_key_problems(_Example, {"HCBF_BACKEND": "fr3", "hcbf_rate_hz": "5"}) == []


@pytest.mark.parametrize("command", sorted(SERVICES))
def test_misspelt_keys_are_caught_for_each_service(command):
    cls = config_class_or_skip(command).config_class
    with pytest.raises(ConfigError, match="bus.conect"):
        load_config(cls, env={"HCBF_BUS__CONECT": '["tcp/router:7447"]'})
    field = next(f.name for f in dataclasses.fields(cls) if f.name != "bus")
    assert env_key_problems(cls, {f"HCBF_{field.upper()}ZZ": "5"}) != []
    assert env_key_problems(cls, {f"HCBF_{field.upper()}": "5", "HCBF_BUS__CELL": "c"}) == []


def test_interpolation_helper():
    assert interpolate("${A:-x}", {}) == "x"
    assert interpolate("${A:-x}", {"A": ""}) == "x"
    assert interpolate("${A-x}", {"A": ""}) == ""
    assert interpolate("${A:-x}/$B/$$", {"A": "a", "B": "b"}) == "a/b/$"
    with pytest.raises(AssertionError):
        interpolate("${A:?needed}", {})


# --------------------------------------------------------------------------------------------
# Dockerfile and .dockerignore


def _dockerfile() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with line continuations joined and comments dropped."""
    text = re.sub(r"\\\n", " ", DOCKERFILE.read_text(encoding="utf-8"))
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            instr, _, rest = line.partition(" ")
            out.append((instr.upper(), rest.strip()))
    return out


def _ignored(path: str) -> bool:
    patterns = [
        line.strip()
        for line in DOCKERIGNORE.read_text(encoding="utf-8").splitlines()
        if line.strip() and not line.startswith("#")
    ]
    ignored = False
    for pat in patterns:
        negate = pat.startswith("!")
        pat = pat.lstrip("!").strip("/")
        if fnmatch.fnmatch(path, pat) or fnmatch.fnmatch(path, pat.replace("**/", "")):
            ignored = not negate
    return ignored


def test_dockerfile_base_user_entrypoint():
    instructions = _dockerfile()
    froms = [a for i, a in instructions if i == "FROM"]
    assert froms == ["python:3.11-slim"]
    users = [a for i, a in instructions if i == "USER"]
    assert users and users[-1] not in ("root", "0"), "the services run as an unprivileged user"
    entry = [a for i, a in instructions if i == "ENTRYPOINT"]
    assert entry == ['["hcbf"]']
    assert any(i == "RUN" and "pip install --no-cache-dir ." in a for i, a in instructions)


def test_dockerfile_copies_every_installed_package():
    """The image gets each package setuptools would install, and each file it needs."""
    from setuptools import find_namespace_packages

    project = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    include = project["tool"]["setuptools"]["packages"]["find"]["include"]
    packages = find_namespace_packages(where=str(REPO), include=include)
    needed = {"pyproject.toml", project["project"]["readme"]} | {p.split(".")[0] for p in packages}
    copied = set()
    for instr, args in _dockerfile():
        if instr == "COPY" and "--from" not in args:
            copied.update(s.strip("./") for s in args.split()[:-1])
    assert needed <= copied, f"not copied into the image: {sorted(needed - copied)}"
    for path in sorted(needed):
        assert not _ignored(path), f".dockerignore excludes {path}, which the image needs"
    # package data named in pyproject.toml
    for pkg, globs in project["tool"]["setuptools"].get("package-data", {}).items():
        for pattern in globs:
            for f in (REPO / pkg.replace(".", "/")).glob(pattern):
                rel = f.relative_to(REPO).as_posix()
                assert not _ignored(rel) and not _ignored(f.name), f".dockerignore excludes {rel}"


def test_dockerignore_keeps_the_context_small():
    for path in (".git", ".venv", "tests", "out", "__pycache__", "hcbf.egg-info"):
        assert _ignored(path), f".dockerignore should exclude {path}"


# --------------------------------------------------------------------------------------------
# Secure by default: mTLS certificates as secrets, one identity per container


def _secrets(svc: dict[str, Any]) -> dict[str, str]:
    """target file name -> secret name."""
    out = {}
    for item in svc.get("secrets", []):
        if isinstance(item, str):
            out[item] = item
        else:
            out[item.get("target") or item["source"]] = item["source"]
    return out


def _identity(name: str, svc: dict[str, Any]) -> str:
    return environment(svc)["HCBF_BUS__IDENTITY"]


IDENTITY_OF = {"perception": "perception", "perception_gpu": "perception", "controller": "controller",
               "safety": "safety", "robot_bridge": "robot_bridge", "robot_bridge_fr3": "robot_bridge",
               "monitor": "monitor", "router": "router"}


def test_every_service_gets_only_its_own_key_as_a_secret():
    from shared.security.certs import IdentityFiles

    doc = compose()
    files = {name: spec["file"] for name, spec in doc["secrets"].items()}
    svcs = doc["services"]
    bus_services = [n for n in svcs if n in IDENTITY_OF]
    assert set(bus_services) == set(IDENTITY_OF), "every container on the bus has an identity"
    for name in bus_services:
        svc = svcs[name]
        ident = IDENTITY_OF[name]
        if name != "router":
            env = environment(svc)
            assert env["HCBF_BUS__CERTS"] == "/run/secrets" and _identity(name, svc) == ident, name
            assert all(ep.startswith("tls/") for ep in yaml.safe_load(env["HCBF_BUS__CONNECT"])), name
        expected = IdentityFiles.of("/run/secrets", ident)
        mounted = _secrets(svc)
        assert set(mounted) == {expected.ca.name, expected.cert.name, expected.key.name}, (name, mounted)
        # each secret is the file `hcbf certs init deploy/certs` writes under that name
        for target, secret in mounted.items():
            assert files[secret] == f"./deploy/certs/{target}", (name, target, files[secret])
    # no container can read another identity's key
    keys = {IDENTITY_OF[n]: {t for t in _secrets(svcs[n]) if t.endswith(".key")} for n in bus_services}
    assert all(ks == {f"{ident}.key"} for ident, ks in keys.items()), keys


def test_router_runs_the_generated_secure_config():
    from hcbf.commands.router import zenohd_config

    router = services()["router"]
    mount = next(v for v in router["volumes"] if "zenoh-router.json5" in v)
    host, target = mount.split(":")[:2]
    assert (REPO / host).resolve() == REPO / "deploy" / "zenoh-router.json5"
    assert f"--config={target}" in router["command"]
    import json

    cfg = json.loads((REPO / "deploy" / "zenoh-router.json5").read_text())
    assert cfg == zenohd_config(["tls/0.0.0.0:7447"], "/run/secrets", "cell0", "sim")
    tls = cfg["transport"]["link"]["tls"]
    assert tls["enable_mtls"] is True
    mounted = set(_secrets(router))
    for key in ("root_ca_certificate", "listen_certificate", "listen_private_key"):
        assert tls[key].startswith("/run/secrets/") and tls[key].rsplit("/", 1)[1] in mounted
    assert cfg["access_control"]["default_permission"] == "deny"


def test_certs_one_shot_service_creates_what_the_secrets_mount(tmp_path):
    svc = services()["certs"]
    assert svc["profiles"] == ["certs"], "one-shot: `docker compose run --rm certs`, not part of `up`"
    script = command_of(svc)[0]
    argv = shlex.split(script.split("&&")[0])
    assert argv[:3] == ["hcbf", "certs", "init"]
    assert "--host" in argv and argv[argv.index("--host") + 1] == "router", "the router's DNS name in its SANs"
    assert any(v.startswith("./deploy/certs:") and v.endswith(":" + argv[3]) for v in svc["volumes"])
    assert "chown -R 10001:10001" in script, "the image's service user must be able to read its key"
    # Running the same init (offline, here) yields every secret file the compose file names.
    from shared.security.certs import init_certs

    init_certs(tmp_path, cell="cell0", hosts=["router"])
    for spec in compose()["secrets"].values():
        assert (tmp_path / Path(spec["file"]).name).is_file(), spec["file"]


@pytest.mark.parametrize("name", sorted(set(IDENTITY_OF) - {"router"}))
def test_healthcheck_probe_presents_the_containers_own_identity(name):
    """The probe can only use the key mounted in its container; the ACL lets that identity
    look up its own liveliness token."""
    from shared.security.acl import grants

    svc = services()[name]
    env = environment(svc)
    argv = svc["healthcheck"]["test"][2:]
    args = cli.build_parser(argv).parse_args(argv)
    probe = health.probe_config(args, env=env)
    assert probe.certs == "/run/secrets" and probe.identity == IDENTITY_OF[name]
    key = health.target_key(args, probe)
    watch = grants(probe.cell)[probe.identity].watch
    assert any(fnmatch.fnmatch(key, expr.replace("**", "*")) for expr in watch), (key, watch)
