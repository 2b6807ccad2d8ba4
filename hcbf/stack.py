"""Start the whole system on this machine: a Zenoh router and the four services, as processes.

``Stack`` is what ``hcbf up``, the pipeline benchmark and the integration tests use. Each
service is a separate OS process (``python -m services.<name> --config FILE``), connected in
client mode to the router started here on a loopback port; the configuration of each is
derived from one scenario (the person for perception, the task for the controller, the filter
parameters for safety, the start configuration for the bridge) and written to a YAML file, so
a run can be reproduced service by service.

``StackMonitor`` is a read-only bus client: it counts messages, measures the end-to-end
latency (a body-part message's source timestamp to the arrival of the ``qdot_safe`` computed
from it, received through the router exactly as the bridge receives it) and the distance
between the robot's spheres and each body part.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from shared.parent_watch import child_env
from shared.summary import sample_summary
from services.scenario import TABLE2, Scenario, load_scenario

SERVICES = ("robot_bridge", "safety", "controller", "perception")  # start order
ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def default_state_dir() -> Path:
    """Where ``hcbf up`` keeps state between runs (certificates): ``$XDG_STATE_HOME/hcbf``."""
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return Path(base) / "hcbf"


def ensure_certs(certs: str | Path, cell: str) -> tuple[Path, bool]:
    """``certs`` with a CA and every identity; created on first use. Returns (dir, created).

    An existing directory is checked, never silently replaced: a missing or broken file is a
    ``CertError`` naming it (fix it, or ``hcbf certs init --force``).
    """
    from shared.security.certs import check_identity, init_certs, revoked
    from shared.security.identities import IDENTITIES

    d = Path(certs).expanduser().resolve()
    created = False
    if not (d / "ca.pem").exists():
        init_certs(d, cell=cell)
        created = True
    gone = revoked(d)
    for identity in IDENTITIES:
        if identity not in gone:
            check_identity(d, identity)
    return d, created


def service_configs(
    scenario: Scenario, scenario_spec: str, seed: int, endpoint: str, cell: str, certs: str = ""
) -> dict[str, dict]:
    """The config file content of each service for ``scenario``."""
    bus: dict[str, Any] = {"connect": [endpoint], "cell": cell}
    if certs:
        bus["certs"] = str(certs)
    s = dict(scenario.safety)
    gamma = s.pop("gamma", 1.0)
    filt: dict[str, Any] = {}
    if isinstance(gamma, dict):
        filt["gamma_levels"] = {int(k): float(v) for k, v in gamma.items()}
    else:
        filt["gamma"] = float(gamma)
    for key in ("beta", "delta_max"):
        if key in s:
            filt[key] = {int(k): float(v) for k, v in (s.pop(key) or {}).items()}
    for key in ("performance_weight", "epsilon", "mode", "max_iter", "max_iter_in", "beta_default"):
        if key in s:
            filt[key] = s.pop(key)
    safety: dict[str, Any] = {"bus": bus, "filter": filt}
    if scenario_spec in TABLE2:
        # A built-in (the paper's Table 2 people) drives the stack with the services' own
        # geometry and margin (wave 2: fr3_hand, epsilon 0.02), not the paper's experiment values.
        filt.pop("epsilon", None)
    else:
        safety.update(geometry=scenario.geometry, tool=scenario.tool, environment=scenario.environment)
    return {
        "robot_bridge": {"bus": bus, "q0": [float(v) for v in scenario.q0]},
        "safety": safety,
        "controller": {"bus": bus, "trajectory": scenario.trajectory, **_controller_fields(scenario)},
        "perception": {"bus": bus, "source": "sim", "scenario": scenario_spec, "seed": int(seed)},
    }


def _controller_fields(scenario: Scenario) -> dict:
    return {k: v for k, v in scenario.controller.items() if k in ("gain", "damping", "null_space_gain")}


@dataclass
class ServiceProcess:
    name: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen | None = None
    exit_code: int | None = None

    def start(self, env: dict[str, str]) -> None:
        log = open(self.log_path, "wb")
        # fork+exec (subprocess) is safe even though the caller may hold Zenoh sessions later;
        # a new session per process, never a fork of one.
        self.proc = subprocess.Popen(
            self.argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env, cwd=ROOT,
            start_new_session=True,
        )
        log.close()

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout: float = 5.0) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.exit_code = self.proc.returncode
        return self.exit_code

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)

    def tail(self, lines: int = 20) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


class Stack:
    """Router + four services as processes; a context manager that always cleans up."""

    def __init__(
        self,
        scenario: str = "hard",
        seed: int = 0,
        cell: str = "up",
        port: int | None = None,
        workdir: str | Path | None = None,
        overrides: dict[str, list[str]] | None = None,
        services: tuple[str, ...] = SERVICES,
        certs: str | Path | None = None,
        insecure: bool = False,
        listen: str | None = None,
        wrap: dict[str, list[str]] | None = None,
    ) -> None:
        self.scenario_spec = str(Path(scenario).resolve()) if Path(scenario).is_file() else scenario
        self.scenario = load_scenario(self.scenario_spec, seed)
        self.seed = seed
        self.cell = cell
        self.secure = not insecure
        self.certs_created = False
        self.certs: Path | None = None
        if self.secure:
            self.certs, self.certs_created = ensure_certs(certs or default_state_dir() / "certs", cell)
        elif certs:
            raise ValueError("--certs and --insecure contradict each other")
        proto = "tls" if self.secure else "tcp"
        if listen:
            if listen.partition("/")[0] != proto:
                raise ValueError(f"--listen {listen}: a {'secure' if self.secure else 'insecure'} stack listens on {proto}/...")
            self.endpoint = listen
            self.port = int(listen.rsplit(":", 1)[1]) if ":" in listen else 0
        else:
            self.port = port or free_port()
            self.endpoint = f"{proto}/127.0.0.1:{self.port}"
        self._tmp = None
        if workdir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="hcbf-up-")
            workdir = self._tmp.name
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.overrides = overrides or {}
        self.service_names = services
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        # The services' config comes from files only, not from this shell's HCBF_* variables.
        for key in [k for k in self.env if k.upper().startswith("HCBF_")]:
            del self.env[key]
        # ... but each stops when this process dies without stopping it (shared/parent_watch.py).
        self.env = child_env(self.env)
        router_argv = [sys.executable, "-m", "hcbf.cli", "router", "--listen", self.endpoint]
        if self.secure:
            router_argv += ["--certs", str(self.certs), "--cell", cell, "--bridge-backend", self.bridge_backend]
        self.router = ServiceProcess("router", router_argv, self.workdir / "router.log")
        configs = service_configs(
            self.scenario, self.scenario_spec, seed, self.endpoint, cell, str(self.certs) if self.secure else ""
        )
        self.processes: dict[str, ServiceProcess] = {}
        for name in services:
            path = self.workdir / f"{name}.yaml"
            path.write_text(yaml.safe_dump(configs[name], sort_keys=False))
            # ``wrap``: an argv prefix per service, e.g. ``ip netns exec NS`` (hcbf chaos's link cuts).
            argv = [*(wrap or {}).get(name, []), sys.executable, "-m", f"services.{name}", "--config", str(path)]
            for item in self.overrides.get(name, []):
                argv += ["--set", item]
            self.processes[name] = ServiceProcess(name, argv, self.workdir / f"{name}.log")

    # -- lifecycle -----------------------------------------------------------------------
    def start_router(self, timeout: float = 15.0) -> None:
        self.router.start(self.env)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if not self.router.alive:
                raise RuntimeError(f"router exited:\n{self.router.tail()}")
            if "router listening" in self.router.tail(50):
                return
            time.sleep(0.05)
        raise RuntimeError(f"router not ready after {timeout} s:\n{self.router.tail()}")

    def start(self) -> "Stack":
        self.start_router()
        for proc in self.processes.values():
            proc.start(self.env)
        return self

    def restart(self, name: str) -> None:
        proc = self.router if name == "router" else self.processes[name]
        proc.stop()
        proc.start(self.env)
        if name == "router":
            deadline = time.monotonic() + 15
            while "router listening" not in proc.tail(5) and time.monotonic() < deadline:
                time.sleep(0.05)

    def stop(self) -> dict[str, int | None]:
        """Stop services (perception and controller first, the bridge last), then the router."""
        codes = {}
        for name in ("perception", "controller", "safety", "robot_bridge"):
            if name in self.processes:
                codes[name] = self.processes[name].stop()
        codes["router"] = self.router.stop()
        return codes

    def kill_all(self) -> None:
        for proc in [*self.processes.values(), self.router]:
            proc.kill()

    def __enter__(self) -> "Stack":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        try:
            self.stop()
        finally:
            self.kill_all()
            if self._tmp is not None:
                self._tmp.cleanup()

    @property
    def bridge_backend(self) -> str:
        """The bridge's backend (``--set backend=...`` override, else ``sim``): decides the ACL."""
        for item in self.overrides.get("robot_bridge", []):
            key, _, value = item.partition("=")
            if key.strip() == "backend":
                return value.strip()
        return "sim"

    def bus_config(self, identity: str = "monitor"):
        """A client config for this stack's router, as ``identity`` (certificates when secure)."""
        from shared.config import BusConfig

        return BusConfig(connect=[self.endpoint], cell=self.cell, connect_timeout_ms=10000,
                         certs=str(self.certs) if self.secure else "", identity=identity if self.secure else "")


@dataclass
class StackMonitor:
    """Read-only observer of a running cell (counts, distances, latency)."""

    bus: Any
    cell: str
    latency_ms: deque = field(default_factory=lambda: deque(maxlen=200_000))
    counts: dict[str, int] = field(default_factory=dict)
    d_min: dict[str, float] = field(default_factory=dict)
    priorities: dict[str, int] = field(default_factory=dict)
    last_status: Any = None
    #: Safety status messages seen, by status, and by stop reason (``status == "stop"``).
    statuses: dict[str, int] = field(default_factory=dict)
    stop_reasons: dict[str, int] = field(default_factory=dict)
    #: The robot states of the last ~1 s (250 Hz), oldest first: a body-part message is measured
    #: against the state nearest its capture stamp, not against whichever state arrived last
    #: (on a busy machine this observer's callbacks lag, and a person or arm moving at 1 m/s
    #: covers 1 cm in 10 ms of that lag).
    states: deque = field(default_factory=lambda: deque(maxlen=256))
    last_parts: Any = None
    last_distance: dict[str, float] = field(default_factory=dict)
    bad: int = 0
    non_finite_commands: int = 0
    #: Distances against this barrier geometry (preset or file); "" = the real robot's surface
    #: (Franka's coarse FR3 + hand model), whatever geometry the safety service uses.
    geometry: str = ""
    #: Compute the robot-person distances on every body-part message (``d_min``...). The
    #: pipeline benchmark turns it off: kinematics on the transport thread would delay the
    #: ``qdot_safe`` samples it times (its callbacks run one after the other). Off, robot
    #: states and body parts are only counted (``last_state`` and ``last_parts`` stay None).
    distances: bool = True
    #: Per first command of each body-part message: (body-part stamp -> safety's command stamp,
    #: command stamp -> arrival here), ms; the two hops of ``latency_ms``.
    hops_ms: deque = field(default_factory=lambda: deque(maxlen=200_000))

    def __post_init__(self) -> None:
        from hcbf.sim import reference_model
        from shared.wire import Keys

        if self.geometry:
            from shared.robot.model import RobotModel

            self.model = RobotModel(geometry=self.geometry)
        else:
            self.model = reference_model()
        self._lock = threading.Lock()
        self._last_parts_stamp = 0
        keys = Keys(self.cell)
        self._subs = [
            self.bus.subscribe(keys.qdot_safe, self._on_safe),
            self.bus.subscribe(keys.robot_state, self._on_state),
            self.bus.subscribe(keys.body_parts, self._on_parts),
            self.bus.subscribe(keys.safety_status, self._on_status),
            self.bus.subscribe(keys.qdot_perf, lambda r: self._count("qdot_perf")),
        ]
        self.started = time.monotonic()

    def _count(self, name: str) -> None:
        with self._lock:
            self.counts[name] = self.counts.get(name, 0) + 1

    def _decode(self, payload: bytes, cls):
        from shared.wire import WireError, decode

        try:
            return decode(payload, cls)
        except WireError:
            with self._lock:
                self.bad += 1
            return None

    def _on_safe(self, rec) -> None:
        from shared.wire import JointVelocityCommand

        wall = time.time_ns()
        self._count("qdot_safe")
        msg = self._decode(rec.payload, JointVelocityCommand)
        if msg is None:
            return
        if not np.isfinite(msg.qdot).all():
            self.non_finite_commands += 1
        # Latency of the first command computed from each body-part message (later commands
        # reuse the same message until the next frame arrives; they are not "computed from it"
        # in the sense of a reaction to it).
        if msg.body_parts_stamp_ns and msg.body_parts_stamp_ns != self._last_parts_stamp:
            self._last_parts_stamp = msg.body_parts_stamp_ns
            with self._lock:
                self.latency_ms.append((wall - msg.body_parts_stamp_ns) / 1e6)
                self.hops_ms.append(((msg.header.stamp_ns - msg.body_parts_stamp_ns) / 1e6,
                                     (wall - msg.header.stamp_ns) / 1e6))

    def _on_state(self, rec) -> None:
        from shared.wire import RobotState

        self._count("robot_state")
        if not self.distances:
            return  # only the distances read it: the pipeline benchmark's observer just counts
        msg = self._decode(rec.payload, RobotState)
        if msg is not None:
            self.states.append(msg)

    def _on_parts(self, rec) -> None:
        from shared.wire import BodyParts

        self._count("body_parts")
        if not self.distances:
            return
        msg = self._decode(rec.payload, BodyParts)
        if msg is None:
            return
        self.last_parts = msg
        state = self.state_at(msg.header.stamp_ns)
        if state is None or not msg.k:
            return
        kin = self.model.compute(state.q)
        surface = kin.geometry.surface_distance(msg.positions, msg.radii).min(axis=1)
        with self._lock:
            for name, prio, value in zip(msg.names, msg.priorities.tolist(), surface.tolist()):
                self.d_min[name] = min(self.d_min.get(name, np.inf), value)
                self.priorities[name] = int(prio)
                self.last_distance[name] = value

    @property
    def last_state(self) -> Any:
        """The newest robot state (None before the first)."""
        states = self.states
        return states[-1] if states else None

    def state_at(self, stamp_ns: int) -> Any:
        """The kept robot state whose stamp is nearest ``stamp_ns`` (None before the first)."""
        best = None
        for state in reversed(list(self.states)):  # a copy: the state callback appends meanwhile
            if best is not None and abs(state.header.stamp_ns - stamp_ns) > abs(best.header.stamp_ns - stamp_ns):
                break
            best = state
        return best

    def _on_status(self, rec) -> None:
        from shared.wire import SafetyStatus

        self._count("safety_status")
        msg = self._decode(rec.payload, SafetyStatus)
        if msg is not None:
            with self._lock:
                self.last_status = msg
                self.statuses[msg.status] = self.statuses.get(msg.status, 0) + 1
                if msg.status == "stop":
                    self.stop_reasons[msg.stop_reason] = self.stop_reasons.get(msg.stop_reason, 0) + 1

    def rates(self, since: dict[str, int], dt: float) -> dict[str, float]:
        with self._lock:
            return {k: (v - since.get(k, 0)) / dt for k, v in self.counts.items()}

    def latency_summary(self) -> dict[str, float]:
        with self._lock:
            values = list(self.latency_ms)
        return sample_summary(values)

    def reset_latency(self) -> None:
        """Forget the latency samples so far (both series at once: they stay paired)."""
        with self._lock:
            self.latency_ms.clear()
            self.hops_ms.clear()

    def latency_report(self) -> tuple[dict[str, float], dict[str, dict[str, float]]]:
        """``(latency summary, hops)`` of one snapshot: the same samples in both (the transport
        thread keeps adding while a caller summarises). The hops split ``latency_ms`` at
        safety's command stamp (same clock: one machine)."""
        with self._lock:
            values, hops = list(self.latency_ms), list(self.hops_ms)
        return sample_summary(values), {
            "parts_to_command": sample_summary(h[0] for h in hops),
            "command_to_arrival": sample_summary(h[1] for h in hops),
        }

    def status_line(self, rates: dict[str, float]) -> str:
        status = self.last_status
        mode = "-" if status is None else status.status + (f" ({status.stop_reason})" if status.stop_reason else "")
        dist = " ".join(f"{n} {v:.2f}m" for n, v in sorted(self.last_distance.items()))
        rate = " ".join(f"{k.split('_')[0] if k != 'qdot_safe' else 'safe'} {v:.0f}/s" for k, v in sorted(rates.items())
                        if k in ("qdot_safe", "robot_state", "body_parts", "qdot_perf"))
        lat = self.latency_summary()
        return f"safety {mode} | {dist or 'no person'} | {rate} | latency p50 {lat['median']:.1f} ms"

    def commands_only(self) -> None:
        """Keep only the ``qdot_safe`` subscription (the latency): a lighter observer, whose
        other subscriptions would otherwise cost the router and these cores their traffic."""
        from shared.wire import Keys

        keep = Keys(self.cell).qdot_safe
        for sub in self._subs:
            if sub.key != keep:
                sub.close()
        self._subs = [sub for sub in self._subs if sub.key == keep]

    def close(self) -> None:
        for sub in self._subs:
            sub.close()
