"""The stack on separate hosts (issue 3): one network namespace per host, joined by a switch.

Topology (``tests/hosts/netns.py``; ``<id>`` is this test process's pid, X derived from it)::

    hcbf-r-<id>  10.199.X.1   router (python -m hcbf.cli router --listen tcp/10.199.X.1:7447)
    hcbf-p-<id>  10.199.X.2   perception (sim person)
    hcbf-s-<id>  10.199.X.3   safety
    hcbf-b-<id>  10.199.X.4   robot_bridge (sim FR3) + controller
    hcbf-o-<id>  10.199.X.10  observer (read-only bus client; JSON lines to this test)
    hcbf-sw-<id>              br0, a Linux bridge with one veth port per host (port-r, ...)

The controller runs on the bridge host: the controller needs the robot state and the robot
PC has it first, and it makes the link cut a stronger test -- while the safety host is cut
off, the controller beside the bridge keeps publishing ``qdot_perf``, and the arm must still
come to rest, because the bridge is moved by ``qdot_safe`` only. Every service connects to
the router as a client; nothing else connects anything: every message crosses the switch.

Rates are lowered to keep two shared cores usable (bridge 500 Hz / state 100 Hz, safety
100 Hz, controller 50 Hz, perception 30 Hz); the watchdog keeps its 50 ms.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np
import pytest
import yaml

from hcbf.stack import service_configs
from services.scenario import load_scenario

from . import netns
from .netns import Feed, NsProcess, Topology

pytestmark = [pytest.mark.hosts, pytest.mark.integration, pytest.mark.timeout(180)]

PORT = 7447
CELL = "hosts"
WATCHDOG_S = 0.05  # the bridge's default
A_MAX = 10.0  # rad/s^2, FR3 joint acceleration limit (the bridge's limiter)
STOP_SLACK_S = 1.0  # Zenoh delivery to the observer, scheduling on 2 shared cores
RESUME_LIMIT_S = 10.0
HOLD_S = 3.0  # how long the link stays cut: longer than the 1 s lease, so both ends drop the session
MOVING = 1e-3  # rad/s

SCENARIO = {
    "duration": 120.0,
    "trajectory": {"type": "circle_xy", "center": [0.45, 0.0, 0.45], "radius": 0.08, "period": 6.0},
    "obstacles": [
        {"name": "head", "priority": 0, "radius": 0.1, "motion": {"type": "static", "start": [-1.5, 1.5, 1.6]}},
        {"name": "right_hand", "priority": 1, "radius": 0.05, "motion": {"type": "static", "start": [-1.5, 1.2, 1.1]}},
    ],
}

RATES = {
    "robot_bridge": {"control_hz": 500.0, "state_hz": 100.0, "watchdog_s": WATCHDOG_S},
    "safety": {"rate_hz": 100.0, "status_hz": 10.0},
    "controller": {"rate_hz": 50.0},
    "perception": {"rate_hz": 30.0, "status_hz": 1.0},
}
#: service -> host role letter (netns.ROLES)
PLACEMENT = {"perception": "p", "safety": "s", "robot_bridge": "b", "controller": "b"}


class Cell:
    def __init__(self, topo: Topology, router: NsProcess, services: dict[str, NsProcess], observer: NsProcess,
                 feed: Feed, workdir):
        self.topo, self.router, self.services, self.observer, self.feed = topo, router, services, observer, feed
        self.workdir = workdir

    def logs(self) -> str:
        return "\n".join(p.tail() for p in [self.router, *self.services.values(), self.observer])

    def wait_for(self, predicate, timeout: float, what: str):
        return self.feed.wait_for(predicate, timeout, what, context=self.logs)

    def status_ok_since(self, t: float):
        return next((e for e in self.feed.since("st", t) if e["status"] == "ok"), None)

    def moving_since(self, t: float):
        return next((e for e in self.feed.since("s", t) if e["dq"] > MOVING and e["m"] == "moving"), None)

    def count_at(self, key: str, t: float) -> int:
        """The observer's count of ``key`` in the last counts line at or before ``t``."""
        lines = [e for e in self.feed.since("c", 0.0) if e["t"] <= t]
        return lines[-1]["n"].get(key, 0) if lines else 0


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.upper().startswith("HCBF_")}
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    reason = netns.unavailable()
    if reason:
        pytest.skip(reason)
    stale = netns.cleanup_stale()
    if stale:
        print(f"\nremoved stale namespaces of earlier runs: {stale}")
    workdir = tmp_path_factory.mktemp("hosts")
    topo = Topology()
    started: list[NsProcess] = []
    env = _env()
    python = sys.executable
    try:
        topo.create()
        endpoint = f"tcp/{topo['r'].ip}:{PORT}"
        scenario_path = workdir / "scenario.yaml"
        scenario_path.write_text(yaml.safe_dump(SCENARIO))
        configs = service_configs(load_scenario(str(scenario_path), 0), str(scenario_path), 0, endpoint, CELL)

        router = NsProcess("router", topo.exec_argv("r", [python, "-m", "hcbf.cli", "router", "--listen", endpoint]),
                           workdir / "router.log", env)
        started.append(router.start())
        deadline = time.monotonic() + 30
        while "router listening" not in router.tail():
            assert router.alive, f"router exited\n{router.tail()}"
            assert time.monotonic() < deadline, f"router not ready\n{router.tail()}"
            time.sleep(0.05)

        services = {}
        for name in ("robot_bridge", "controller", "safety", "perception"):
            path = workdir / f"{name}.yaml"
            path.write_text(yaml.safe_dump({**configs[name], **RATES[name]}, sort_keys=False))
            argv = topo.exec_argv(PLACEMENT[name], [python, "-m", f"services.{name}", "--config", str(path)])
            services[name] = NsProcess(name, argv, workdir / f"{name}.log", env)
            started.append(services[name].start())

        observer = NsProcess(
            "observer",
            topo.exec_argv("o", [python, str(netns.REPO / "tests" / "hosts" / "netns.py"), "observe",
                                 "--connect", endpoint, "--cell", CELL]),
            workdir / "observer.log", env, stdout_pipe=True,
        )
        started.append(observer.start())
        feed = Feed(observer)
        c = Cell(topo, router, services, observer, feed, workdir)
        if not feed.ready.wait(30):
            raise AssertionError(f"observer did not connect\n{c.logs()}")
        print(f"\nhosts {', '.join(f'{netns.ROLES[h.role]} {h.ns} {h.ip}' for h in topo.hosts.values())}; "
              f"logs in {workdir}")
        yield c
    finally:
        # Stop in the order Stack.stop uses (the bridge last of the services), then the rest.
        order = ["perception", "controller", "safety", "robot_bridge", "observer", "router"]
        for proc in sorted(started, key=lambda p: order.index(p.name)):
            proc.stop()
        topo.destroy()
        left = [ns for ns in netns.list_namespaces() if ns.endswith(f"-{topo.run_id}")]
        assert not left, f"namespaces left behind: {left}"


def test_each_service_runs_on_its_own_host(cell):
    expected = {name: cell.topo[role].ns for name, role in PLACEMENT.items()}
    expected |= {"router": cell.topo["r"].ns, "observer": cell.topo["o"].ns}
    actual = {p.name: netns.namespace_of(p.proc.pid) for p in [cell.router, *cell.services.values(), cell.observer]}
    assert actual == expected
    # Every host's client reaches the router over the switch (controller + bridge share 10.199.X.4).
    want = {cell.topo[r].ip for r in ("p", "s", "b", "o")}
    peers = cell.wait_for(lambda: (p := cell.topo.established_peers("r", PORT)) >= want and p, 60,
                          f"TCP connections from {sorted(want)} to the router")
    assert peers <= want | {cell.topo["r"].ip}, peers


def test_closed_loop_across_hosts(cell):
    t0 = time.monotonic()
    ok = cell.wait_for(lambda: cell.status_ok_since(0.0), 90, "safety status ok")
    moving = cell.wait_for(lambda: cell.moving_since(0.0), 30, "the robot to move (|dq| > 0)")
    print(f"\nstatus ok after {ok['t'] - t0:.1f} s of waiting; moving at |dq| {moving['dq']:.3f} rad/s")
    # Past the transient from q0 onto the circle, the arm follows the controller's circle.
    time.sleep(max(0.0, moving["t"] + 7.0 - time.monotonic()))
    t1 = time.monotonic()
    time.sleep(2.0)
    states = cell.feed.since("s", t1)
    errors = [e["err"] for e in states if e["err"] is not None]
    modes = {m: sum(e["m"] == m for e in states) for m in {e["m"] for e in states}}
    rate = len(states) / 2.0
    print(f"tracking error median {np.median(errors) * 1000:.1f} mm over {len(errors)} states "
          f"({rate:.0f} states/s), modes {modes}")
    assert len(states) > 50, f"{len(states)} robot states in 2 s"
    assert np.median(errors) < 0.03, f"tracking error median {np.median(errors):.3f} m"
    assert max(e["dq"] for e in states) > MOVING
    # A loaded machine may delay a qdot_safe past the 50 ms watchdog now and then (a short
    # stop): seen for up to ~3 % of the states with two copies of this test on 2 cores.
    assert modes.get("moving", 0) >= 0.9 * len(states), modes
    assert cell.feed.latest("st")["status"] == "ok"
    n1, n0 = cell.count_at("qdot_safe", time.monotonic()), cell.count_at("qdot_safe", t1)
    assert n1 - n0 > 100, f"{n1 - n0} qdot_safe in 2 s"


@pytest.mark.parametrize("side", ["host", "switch"])
def test_cutting_the_safety_link_stops_the_robot_and_restoring_resumes(cell, side):
    cell.wait_for(lambda: cell.status_ok_since(time.monotonic() - 0.5), 30, "status ok")
    cell.wait_for(lambda: cell.moving_since(time.monotonic() - 0.2), 30, "the robot moving")
    time.sleep(0.5)
    recent = cell.feed.since("s", time.monotonic() - 0.5)
    dq_max = max(e["dq"] for e in recent)
    bound = WATCHDOG_S + dq_max / A_MAX

    t_cut = time.monotonic()
    cell.topo.set_link("s", up=False, side=side)
    try:
        rest = cell.wait_for(
            lambda: next((e for e in cell.feed.since("s", t_cut) if e["dq"] < MOVING and e["m"] == "stopped"), None),
            bound + 5.0, "the robot at rest after the cut")
        stopping = next((e for e in cell.feed.since("s", t_cut) if e["m"] != "moving"), rest)
        elapsed = rest["t"] - t_cut
        print(f"\n[{side} side cut] bridge stopping after {(stopping['t'] - t_cut) * 1000:.0f} ms, at rest "
              f"{elapsed * 1000:.0f} ms after the cut (|dq| was {dq_max:.3f} rad/s; watchdog + ramp bound "
              f"{bound * 1000:.0f} ms + delivery)")
        assert elapsed < bound + STOP_SLACK_S, f"at rest only {elapsed:.3f} s after the cut"

        # While cut off: the arm stays at rest although the controller (beside the bridge)
        # keeps publishing qdot_perf; no qdot_safe reaches the rest of the cell.
        time.sleep(max(0.0, t_cut + HOLD_S - time.monotonic()))
        t_end = time.monotonic()
        held = cell.feed.since("s", rest["t"])
        assert held and all(e["m"] == "stopped" and e["dq"] < MOVING for e in held), \
            [e for e in held if e["m"] != "stopped" or e["dq"] >= MOVING][:5]
        assert len(held) > 0.5 * 100 * (t_end - rest["t"]), "robot states kept coming from the bridge host"
        perf = cell.count_at("qdot_perf", t_end) - cell.count_at("qdot_perf", rest["t"])
        safe = cell.count_at("qdot_safe", t_end) - cell.count_at("qdot_safe", rest["t"] + 0.3)
        assert perf > 20, f"controller published {perf} qdot_perf during the cut"
        assert safe == 0, f"{safe} qdot_safe arrived while the safety host was cut off"
        assert cell.topo["s"].ip not in cell.topo.established_peers("r", PORT), "router still has the safety session"
        assert cell.services["safety"].alive, cell.services["safety"].tail()
    finally:
        t_restore = time.monotonic()
        cell.topo.set_link("s", up=True, side=side)

    ok = cell.wait_for(lambda: cell.status_ok_since(t_restore), RESUME_LIMIT_S + 5, "status ok after restoring")
    moving = cell.wait_for(lambda: cell.moving_since(t_restore), RESUME_LIMIT_S + 5, "motion after restoring")
    print(f"[{side} side cut] after restoring the link: status ok in {ok['t'] - t_restore:.2f} s, "
          f"moving again in {moving['t'] - t_restore:.2f} s (link cut for {t_restore - t_cut:.1f} s)")
    assert ok["t"] - t_restore < RESUME_LIMIT_S
    assert all(p.alive for p in cell.services.values()), cell.logs()
