"""``hcbf health`` (the compose healthcheck) against a real Python Zenoh router on 127.0.0.1.

Each check runs ``python -m hcbf.cli health ...`` as a subprocess, exactly as Docker runs
``hcbf health`` in a container, with HCBF_* variables of this process removed. Routers come
from the ``router`` fixture (killed at teardown); every Bus is closed by a ``with`` block and
every helper process is killed in ``finally``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from hcbf.commands.services import SERVICES, service_class
from shared.bus import Bus
from shared.wire.keys import Keys
from support import REPO, client as _client

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

CELL = "healthtest"
#: Interpreter start-up + zenoh import + session open, on top of --timeout (2 shared cores).
STARTUP_ALLOWANCE_S = 4.0


def base_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.upper().startswith("HCBF_")}
    env.update(extra)
    return env


def run_health(*args: str, env: dict[str, str] | None = None, timeout: float = 30.0):
    start = time.monotonic()
    result = subprocess.run(
        [sys.executable, "-m", "hcbf.cli", "health", *args],
        cwd=REPO,
        env=env if env is not None else base_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    return result, time.monotonic() - start


def one_line(result: subprocess.CompletedProcess, stream: str) -> str:
    text = getattr(result, stream)
    other = result.stderr if stream == "stdout" else result.stdout
    lines = [line for line in text.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one line on {stream}: {text!r} (other stream: {other!r})"
    return lines[0]


def client(endpoint: str, cell: str = CELL) -> Bus:
    return _client(endpoint, cell, connect_timeout_ms=10_000)


def test_alive_service_is_healthy(router):
    key = Keys(CELL).liveliness("safety")
    with client(router.endpoint) as bus:
        bus.declare_liveliness(key)
        result, _ = run_health(
            "--service", "safety", "--cell", CELL, "--connect", router.endpoint, "--timeout", "5"
        )
    assert result.returncode == 0, (result.stdout, result.stderr)
    line = one_line(result, "stdout")
    assert line.startswith("healthy:") and key in line


def test_missing_service_is_unhealthy_within_the_timeout(router):
    with client(router.endpoint) as bus:
        bus.declare_liveliness(Keys(CELL).liveliness("safety"))  # another service is alive
        timeout = 1.5
        result, elapsed = run_health(
            "--service", "controller", "--cell", CELL, "--connect", router.endpoint,
            "--timeout", str(timeout),
        )
    assert result.returncode == 1, (result.stdout, result.stderr)
    line = one_line(result, "stderr")
    assert line.startswith("unhealthy:") and Keys(CELL).liveliness("controller") in line
    assert elapsed < timeout + STARTUP_ALLOWANCE_S, f"took {elapsed:.2f} s with --timeout {timeout}"


def test_token_in_another_cell_does_not_count(router):
    with client(router.endpoint, cell="othercell") as bus:
        bus.declare_liveliness(Keys("othercell").liveliness("safety"))
        result, _ = run_health(
            "--service", "safety", "--cell", CELL, "--connect", router.endpoint, "--timeout", "1"
        )
        assert result.returncode == 1
        result, _ = run_health(
            "--service", "safety", "--cell", "othercell", "--connect", router.endpoint, "--timeout", "5"
        )
        assert result.returncode == 0, (result.stdout, result.stderr)


def test_withdrawn_token_is_unhealthy(router):
    args = ("--service", "perception", "--cell", CELL, "--connect", router.endpoint)
    with client(router.endpoint) as bus:
        token = bus.declare_liveliness(Keys(CELL).liveliness("perception"))
        result, _ = run_health(*args, "--timeout", "5")
        assert result.returncode == 0, (result.stdout, result.stderr)
        token.close()
        result, elapsed = run_health(*args, "--timeout", "1")
        assert result.returncode == 1, (result.stdout, result.stderr)
        assert elapsed < 1 + STARTUP_ALLOWANCE_S


def test_defaults_come_from_the_service_environment(router):
    """Inside a container only the service's HCBF_BUS__* variables say where to look; the probe
    stays a client even when the service itself is a listening peer."""
    env = base_env(
        HCBF_BUS__CONNECT=f'["{router.endpoint}"]',
        HCBF_BUS__CELL=CELL,
        HCBF_BUS__MODE="peer",
        HCBF_BUS__LISTEN=f'["{router.endpoint}"]',  # taken by the router: a peer would fail
        HCBF_SAFETY__GAMMA="2.0",  # another service's variable: ignored
    )
    with client(router.endpoint) as bus:
        bus.declare_liveliness(Keys(CELL).liveliness("robot_bridge"))
        result, _ = run_health("--service", "robot_bridge", "--timeout", "5", env=env)
    assert result.returncode == 0, (result.stdout, result.stderr)


def test_router_check(router):
    result, _ = run_health("--service", "router", "--connect", router.endpoint, "--timeout", "5")
    assert result.returncode == 0, (result.stdout, result.stderr)
    assert one_line(result, "stdout").startswith("healthy: router reachable")
    router.kill()
    timeout = 1.0
    result, elapsed = run_health("--service", "router", "--connect", router.endpoint, "--timeout", str(timeout))
    assert result.returncode == 1, (result.stdout, result.stderr)
    assert one_line(result, "stderr").startswith("unhealthy: no router reachable")
    assert elapsed < timeout + STARTUP_ALLOWANCE_S


def test_no_router_is_unhealthy_within_the_timeout(free_port):
    timeout = 1.0
    result, elapsed = run_health(
        "--service", "safety", "--connect", f"tcp/127.0.0.1:{free_port}", "--timeout", str(timeout)
    )
    assert result.returncode == 1
    assert "no router reachable" in one_line(result, "stderr")
    assert elapsed < timeout + STARTUP_ALLOWANCE_S


@pytest.mark.parametrize(
    "args, env, message",
    [
        (("--service", "a/b"), {}, "service must be"),
        (("--service", "safety", "--timeout", "0"), {}, "--timeout must be a finite number > 0"),
        (("--service", "safety"), {"HCBF_BUS__CONECT": "tcp/x:1"}, "did you mean 'connect'"),
        (("--service", "safety", "--connect", "nonsense"), {}, "not of the form"),
    ],
    ids=["bad-name", "bad-timeout", "env-typo", "bad-endpoint"],
)
def test_bad_input_is_unhealthy_with_a_reason(args, env, message):
    result, elapsed = run_health(*args, env=base_env(**env))
    assert result.returncode == 1, (result.stdout, result.stderr)
    assert message in one_line(result, "stderr")
    assert elapsed < STARTUP_ALLOWANCE_S


def _service_ready(name: str) -> None:
    module = SERVICES[name].split(":")[0]
    try:
        service_class(name)
    except ModuleNotFoundError as exc:
        if exc.name and module.startswith(exc.name):
            pytest.skip(f"{module} does not exist yet (being written): {exc}")
        raise


@pytest.mark.parametrize("name", ["robot_bridge", "safety"])
def test_healthcheck_sees_a_real_service(router, name):
    """The compose command (``hcbf <name>``, settings from the environment) and then the
    compose healthcheck: healthy while it runs, unhealthy once it stopped on SIGTERM."""
    _service_ready(name)
    env = base_env(HCBF_BUS__CONNECT=f'["{router.endpoint}"]', HCBF_BUS__CELL=CELL)
    check = ("--service", name, "--connect", router.endpoint)
    proc = subprocess.Popen(
        [sys.executable, "-m", "hcbf.cli", name],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 40
        while True:
            assert proc.poll() is None, f"{name} exited with {proc.returncode}: {proc.stderr.read()}"
            result, _ = run_health(*check, "--timeout", "2", env=env)
            if result.returncode == 0:
                break
            assert time.monotonic() < deadline, f"{name} never became healthy: {result.stderr}"
            time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
        result, _ = run_health(*check, "--timeout", "1", env=env)
        assert result.returncode == 1, (result.stdout, result.stderr)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        if proc.stderr is not None:
            proc.stderr.close()
