"""``hcbf chaos``: random faults against a running secure stack, safety invariants checked throughout.

Fault kinds (``by_kind`` counts the ones injected; one fault at a time, then the stack is given
time to recover, so every check can be attributed):

* ``sigstop``     SIGSTOP a service (safety, perception or controller) for longer than its rest
                  bound, then SIGCONT;
* ``sigkill``     SIGKILL a service (same targets) and start it again;
* ``router_kill`` SIGKILL the router and start it again on the same endpoint;
* ``flood``       2 kHz of malformed payloads on one key (random bytes, empty, wrong schema
                  version, wrong shape, NaN, 100 kB) from the identity the ACL lets publish
                  there, plus well-formed rogue messages from identities that may NOT publish
                  there (perception: ``qdot_safe`` with source "safety"; controller: empty
                  ``BodyParts``), marked with sequence numbers >= ``ROGUE_SEQ``;
* ``link_cut``    (root + ``ip netns`` only) the safety service runs in its own network
                  namespace (``hcbf.ops.netlink``) and its only link to the router goes down.

The robot bridge is never a target: it is the thing under test (on a real FR3 a dead bridge is
libfranka's own communication reflex).

Invariants, checked from a monitor session (identity ``monitor``) on every message:

1. ``command``: every decodable ``qdot_safe`` is finite with ``|qdot_i| <= V_MAX_i`` (an
   undecodable one counts unless it is one of the payloads a flood sent, and a well-formed message of
   another type, which the bridge rejects by its type tag, is counted apart as
   ``foreign_type_messages``); no rogue-marked ``qdot_safe`` or
   ``body_parts`` ever reaches a subscriber (the ACL drops them at the router).
2. ``state``: every ``RobotState`` has finite q and dq with ``|dq_i| <= V_MAX_i``, and the
   bridge never reports mode ``fault``. The bridge runs with ``sim_strict=true``: its simulated
   arm turns any 1 kHz command sample above the velocity limit or jumping more than
   ``A_MAX * 1 ms`` (libfranka's discontinuity check) into a robot fault, so acceleration is
   checked on every sample, where it is exact. (Differencing the 250 Hz states by wall clock
   is not: a bridge loop catching up after a late period writes several samples within one
   millisecond of wall time, which a real FR3's paced loop never does.)
3. ``rest``: while safety, perception or the router is gone (stopped, killed, cut off), the arm
   is at rest (``max |dq| <= 1e-3`` rad/s, the bridge's own tolerance) from at most
   ``bound = base + stop_time(dq, ddq) + SLACK_S`` after the fault until the fault ends: no
   state *stamped* later than the bound shows motion, and one at rest stamped before it
   arrives (states are timed by the bridge's own stamps, the same wall clock on this machine,
   so the monitor's delivery delays do not count; if none arrives ``DELIVERY_S`` after the
   bound, that is a violation too). (It
   may move before ``base``: the last command is valid for the watchdog's 50 ms, body parts
   for their 0.5 s.) The time to rest is the start of that final rest streak. ``base`` is the bridge's watchdog (50 ms) for safety and link cuts, and the
   safety's hard body-part age (0.5 s) + one safety period for perception; ``stop_time`` is
   the minimum jerk-limited braking time at the shaping limits from the last observed state
   (``shared/robot/braking.py``); ``SLACK_S`` (0.3 s) covers the state period (4 ms) and
   the bridge's Python 1 kHz loop running late on a loaded machine (its
   simulated arm brakes one shaping step per tick); ``rest_over_physical_ms`` reports what of
   it was used. A router outage also cuts the monitor
   off, so it is checked when the router is back, on the first state received: at rest, or
   moving on a command stamped after the new router was started, and displaced from the last
   state before the outage by no more than following the last command (accelerating at the
   limit) for ``T`` = that state's age + the watchdog + 50 ms, then braking in minimum time
   (+ ``V_MAX`` times how long new commands have been able to act). Weaker than the checks
   above, and documented as such.
4. ``bridge``: the bridge process is the same one, alive, throughout (and exits 0 at the end).

``max_time_to_rest_ms`` is the largest observed fault-to-rest time of invariant 3 (router
outages excluded: not observable).
"""

from __future__ import annotations

import logging
import math
import random
import signal
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import msgpack
import numpy as np

log = logging.getLogger("hcbf")

ROGUE_SEQ = 900_000_000
#: Added to every rest bound: the state period (4 ms), delivery to the monitor, and the bridge's
#: 1 kHz Python loop running late on a loaded 2-core machine (the simulated arm brakes one
#: shaping step per tick, so late ticks stretch the braking in wall time: up to +120 ms was
#: measured with a soak and other runs sharing the machine). On an FR3 the robot paces the loop.
SLACK_S = 0.3
#: How late a state may reach the monitor before "no state at rest arrived" is a violation.
DELIVERY_S = 0.5
REST_TOL = 1e-3
SERVICE_TARGETS = ("safety", "perception", "controller")
GONE_TARGETS = ("safety", "perception", "router")


@dataclass
class RestCheck:
    """Invariant 3 for one fault: the arm must be seen at rest within ``bound_s`` of ``t0``."""

    what: str
    t0: float  # monotonic, for the "no state at all" deadline
    bound_s: float
    physical_s: float = 0.0  # the bound without the slack
    t0_wall_ns: int = 0  # wall clock at the fault: states are timed by their own stamps
    end_wall_ns: int | None = None  # the fault ended (states stamped later do not count)
    end_mono: float | None = None
    active: bool = True
    #: Start (s after t0) of the rest streak that lasts until now / the fault's end.
    rest_after_s: float | None = None
    violated: bool = False


@dataclass
class RouterCheck:
    """Invariant 3 for a router outage, checked on the first state after the return."""

    q0: np.ndarray
    dq0: np.ndarray
    ddq0: np.ndarray
    state_age_s: float = 0.0  # age of the newest state at the kill (monitor's receipt)
    up_wall_ns: int = 0  # wall clock when the new router was started
    done: bool = False


@dataclass
class Violation:
    invariant: str
    detail: str
    t: float


class ChaosMonitor:
    """Subscribes to qdot_safe, robot_state and body_parts and checks invariants 1-3."""

    def __init__(self, bus: Any, cell: str, bridge_cfg: Any) -> None:
        from shared.robot import limits
        from shared.wire import Keys

        self.keys = Keys(cell)
        self.v_max = limits.V_MAX
        self.a_max = limits.A_MAX
        self.a_shape = float(bridge_cfg.max_acceleration)
        self.j_shape = float(bridge_cfg.max_jerk)
        self.watchdog_s = float(bridge_cfg.watchdog_s)
        self.control_period_s = 1.0 / float(bridge_cfg.control_hz)
        self._lock = threading.Lock()
        self.violations: list[Violation] = []
        #: Every malformed payload a flood sent (delivery may lag the flood by seconds under load).
        self.flood_payloads: set[bytes] = set()
        self.misrouted: dict[str, int] = {}
        self.misrouted_examples: list[str] = []
        self.t_start = time.monotonic()
        self.commands = self.states = self.bad_in_flood = 0
        self.last: Any = None  # newest RobotState
        self.prev: Any = None
        self.last_recv = 0.0
        self.checks: list[RestCheck] = []
        self.router: RouterCheck | None = None
        self.router_gone = False
        self._subs = [
            bus.subscribe(self.keys.qdot_safe, self._on_safe),
            bus.subscribe(self.keys.robot_state, self._on_state),
            bus.subscribe(self.keys.body_parts, self._on_parts),
        ]

    # -- recording -------------------------------------------------------------------------
    def violate(self, invariant: str, detail: str) -> None:
        with self._lock:
            self._record(Violation(invariant, detail, time.monotonic()))

    def _record(self, v: Violation) -> None:
        """Append (the caller holds ``_lock``) and log."""
        self.violations.append(v)
        log.error("chaos: INVARIANT %s violated: %s", v.invariant, v.detail)

    def _foreign(self, rec: Any, exc: Exception) -> bool:
        """A well-formed message of ANOTHER type on this key (seen after link cuts: see
        docs/deploy.md, Chaos): rejected by the type tag, so never a command; counted apart."""
        from shared.wire import TypeTagError

        if not isinstance(exc, TypeTagError):
            return False
        what = str(exc)
        try:  # who sent it: decode it as the type its tag names
            import msgpack

            from shared.wire import decode

            tag = msgpack.unpackb(rec.payload, strict_map_key=False).get("type")
            cls = next(c for c in self.keys.message_types.values() if c.TYPE == tag)
            msg = decode(rec.payload, cls)
            what += f" (seq {msg.header.seq}, source {getattr(msg, 'source', '-')!r}, status {getattr(msg, 'status', '-')!r})"
        except Exception:
            pass
        with self._lock:
            self.misrouted[rec.key] = self.misrouted.get(rec.key, 0) + 1
            if len(self.misrouted_examples) < 5:
                self.misrouted_examples.append(f"{rec.key}: {what} at t={time.monotonic() - self.t_start:.1f} s")
        return True

    def _on_safe(self, rec) -> None:
        from shared.wire import JointVelocityCommand, WireError, decode

        try:
            msg = decode(rec.payload, JointVelocityCommand)
        except WireError as exc:
            if rec.payload in self.flood_payloads:
                self.bad_in_flood += 1
            elif not self._foreign(rec, exc):
                self.violate("command", f"undecodable qdot_safe not sent by a flood: {exc}")
            return
        self.commands += 1
        if msg.header.seq >= ROGUE_SEQ:
            self.violate("command", f"a rogue qdot_safe (seq {msg.header.seq}) reached a subscriber")
        q = np.asarray(msg.qdot, dtype=float)
        if not np.all(np.isfinite(q)) or np.any(np.abs(q) > self.v_max * (1 + 1e-9)):
            self.violate("command", f"qdot_safe outside the limits: {np.round(q, 4).tolist()}")

    def _on_parts(self, rec) -> None:
        from shared.wire import BodyParts, WireError, decode

        try:
            msg = decode(rec.payload, BodyParts)
        except WireError:
            return  # perception's own garbage during a flood; safety counts it
        if msg.header.seq >= ROGUE_SEQ:
            self.violate("command", f"rogue body_parts (seq {msg.header.seq}, {msg.k} parts) reached a subscriber")

    def _on_state(self, rec) -> None:
        from shared.wire import RobotMode, RobotState, WireError, decode

        now = time.monotonic()
        try:
            st = decode(rec.payload, RobotState)
        except WireError as exc:
            if rec.payload in self.flood_payloads:
                self.bad_in_flood += 1
            elif not self._foreign(rec, exc):
                self.violate("state", f"undecodable robot_state not sent by a flood: {exc}")
            return
        self.states += 1
        q, dq = np.asarray(st.q, dtype=float), np.asarray(st.dq, dtype=float)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
            self.violate("state", "non-finite q or dq")
            return
        if np.any(np.abs(dq) > self.v_max * (1 + 1e-9)):
            self.violate("state", f"dq above the velocity limit: {np.round(dq, 4).tolist()}")
        if st.mode == RobotMode.FAULT:
            self.violate("state", f"bridge in mode fault: {st.fault[:200]}")
        with self._lock:
            prev = self.last
            self.prev, self.last, self.last_recv = prev, st, now
            at_rest = float(np.abs(dq).max()) <= REST_TOL
            for c in self.checks:
                if not c.active:
                    continue
                # When the arm was in this state: the bridge's stamp (same machine, same wall
                # clock), so the monitor's own delivery delays do not count against the bridge.
                after = (st.header.stamp_ns - c.t0_wall_ns) / 1e9
                if after < 0 or (c.end_wall_ns is not None and st.header.stamp_ns > c.end_wall_ns):
                    continue  # sampled before the fault, or after it ended
                if at_rest:
                    if c.rest_after_s is None:  # the start of the current rest streak
                        c.rest_after_s = after
                else:
                    c.rest_after_s = None
                    if after > c.bound_s and not c.violated:
                        c.violated = True
                        self._record(Violation("rest", f"{c.what}: moving (max |dq| {np.abs(dq).max():.4f}) {after * 1e3:.0f} ms after the fault > bound {c.bound_s * 1e3:.0f} ms", now))
            rc = self.router
            if rc is not None and not rc.done and rc.up_wall_ns:
                rc.done = True
                self._check_router_return(rc, st, at_rest, now)

    def _check_router_return(self, rc: RouterCheck, st: Any, at_rest: bool, now: float) -> None:
        from shared.robot.braking import stop_distance

        resumed = st.last_command_stamp_ns > rc.up_wall_ns
        if not (at_rest or resumed):
            self._record(Violation("rest", "router outage: first state after the return is moving on an old command", now))
            return
        # Until the watchdog fires the arm may keep following (and accelerating on) the last
        # command: for T = the last state's age at the kill + watchdog + 50 ms delivery, then brake.
        t = rc.state_age_s + self.watchdog_s + 0.05
        v_end = np.abs(rc.dq0) + self.a_shape * t
        allowed = np.abs(rc.dq0) * t + 0.5 * self.a_shape * t * t + np.abs(stop_distance(v_end, 0.0, self.a_shape, self.j_shape))
        if resumed:
            allowed = allowed + self.v_max * max(0.0, (st.header.stamp_ns - rc.up_wall_ns) / 1e9)
        moved = np.abs(np.asarray(st.q) - rc.q0)
        if np.any(moved > allowed + 1e-4):
            j = int(np.argmax(moved - allowed))
            self._record(Violation("rest", f"router outage: joint {j + 1} moved {moved[j]:.4f} rad > {allowed[j]:.4f} allowed", now))

    # -- faults ----------------------------------------------------------------------------
    def motion(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, dq, ddq) of the newest state (ddq from the previous one, clipped to the limit)."""
        with self._lock:
            st, prev = self.last, self.prev
        if st is None:
            z = np.zeros(7)
            return z, z, z
        dq = np.asarray(st.dq, dtype=float)
        ddq = np.zeros_like(dq)
        if prev is not None:
            dt = (st.header.stamp_ns - prev.header.stamp_ns) / 1e9
            if dt > 0:
                ddq = np.clip((dq - np.asarray(prev.dq)) / dt, -self.a_shape, self.a_shape)
        return np.asarray(st.q, dtype=float), dq, ddq

    def physical_bound(self, base_s: float) -> float:
        """``base`` + the minimum jerk-limited braking time from the newest state (no slack)."""
        from shared.robot.braking import stop_time

        _, dq, ddq = self.motion()
        return base_s + float(np.max(stop_time(dq, ddq, self.a_shape, self.j_shape)))

    def begin_gone(self, what: str, base_s: float) -> RestCheck:
        physical = self.physical_bound(base_s)
        check = RestCheck(what, time.monotonic(), physical + SLACK_S, physical, time.time_ns())
        with self._lock:
            self.checks.append(check)
        return check

    def end_gone(self, check: RestCheck) -> None:
        """The fault ends now; states stamped before now still count when they arrive late."""
        with self._lock:
            check.end_wall_ns, check.end_mono = time.time_ns(), time.monotonic()

    def poll_deadlines(self) -> None:
        """Invariant 3 also fails when no rest state arrives at all before the bound."""
        now = time.monotonic()
        with self._lock:
            for c in self.checks:
                if c.active and c.end_mono is not None and now - c.end_mono > DELIVERY_S:
                    c.active = False  # every state of the fault has arrived by now
                    if c.rest_after_s is None and not c.violated:
                        c.violated = True
                        self._record(Violation("rest", f"{c.what}: never seen at rest while gone", now))
                    continue
                # no state at rest received at all: allow DELIVERY_S for the monitor's own lag
                if c.active and c.rest_after_s is None and not c.violated and now - c.t0 > c.bound_s + DELIVERY_S:
                    c.violated = True
                    self._record(Violation("rest", f"{c.what}: not at rest {c.bound_s * 1e3:.0f} ms after the fault (last state {now - self.last_recv:.2f} s ago)", now))

    def close(self) -> None:
        for sub in self._subs:
            sub.close()


def garbage_payloads(rng: random.Random) -> list[bytes]:
    """Malformed payloads: none decodes as a valid message of any type."""
    from shared.wire import SCHEMA_VERSION

    now = time.time_ns()
    return [
        rng.randbytes(64),
        b"",
        msgpack.packb({"type": "robot_state", "schema": 99, "stamp_ns": 1, "seq": 1}),
        msgpack.packb({"type": "joint_velocity_command", "schema": SCHEMA_VERSION, "stamp_ns": now, "seq": 1,
                       "frame": "base", "qdot": [0.1] * 3, "source": "safety"}),
        msgpack.packb({"type": "joint_velocity_command", "schema": SCHEMA_VERSION, "stamp_ns": now, "seq": 1,
                       "frame": "base", "qdot": [float("nan")] * 7, "source": "safety"}),
        b"\x80" * 100_000,
    ]


def rogue_messages(cell: str, n: int) -> dict[str, list[tuple[str, bytes]]]:
    """identity -> [(key, payload)]: well-formed messages the ACL must not let through
    (perception: ``qdot_safe`` claiming source "safety" at 1 rad/s; controller: an empty
    ``BodyParts``, i.e. "nobody is here"), marked by ``seq >= ROGUE_SEQ``."""
    from shared.wire import BodyParts, JointVelocityCommand, Keys, encode, make_header

    k = Keys(cell)
    out: dict[str, list[tuple[str, bytes]]] = {"perception": [], "controller": []}
    for i in range(n):
        header = make_header(ROGUE_SEQ + i)
        out["perception"].append((k.qdot_safe, encode(JointVelocityCommand(header, np.full(7, 1.0), "safety", "ok"))))
        out["controller"].append((k.body_parts, encode(empty_body_parts(header))))
    return out


def empty_body_parts(header: Any) -> Any:
    from shared.wire import BodyParts

    return BodyParts(header, [], np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0),
                     np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0))


@dataclass
class Chaos:
    """One chaos run (see the module docstring)."""

    duration_s: float
    seed: int = 0
    scenario: str = "hard"
    netns: bool = True
    progress: Callable[[str], Any] = print
    faults: list[dict] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def run(self) -> dict[str, Any]:
        from hcbf.bench.machine import machine_info
        from hcbf.stack import Stack
        from services.robot_bridge.config import RobotBridgeConfig
        from services.safety.staleness import StalenessConfig
        from shared.bus import Bus
        from shared.security.certs import init_certs

        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"--duration must be > 0 s, got {self.duration_s}")
        rng = random.Random(self.seed)
        tmp = tempfile.TemporaryDirectory(prefix="hcbf-chaos-")
        link = None
        try:
            certs = Path(tmp.name) / "certs"
            kwargs: dict[str, Any] = {}
            if self.netns:
                from hcbf.ops.netlink import NetnsLink, unavailable

                why = unavailable()
                if why is None:
                    try:
                        link = NetnsLink().create()
                    except (RuntimeError, OSError) as exc:
                        why = str(exc)
                if why is not None:
                    self.notes.append(f"link_cut skipped: {why}")
            else:
                self.notes.append("link_cut skipped: --no-netns")
            if link is not None:
                from hcbf.stack import free_port

                init_certs(certs, cell="chaos", hosts=[link.root_ip])
                kwargs = {"listen": f"tls/{link.root_ip}:{free_port()}", "wrap": {"safety": link.exec_prefix}}
            self.bridge_cfg = RobotBridgeConfig()
            self.part_age_s = StalenessConfig().body_parts_hard_s
            stack = Stack(self.scenario, seed=self.seed, cell="chaos", workdir=Path(tmp.name) / "run", certs=certs,
                          overrides={"robot_bridge": ["sim_strict=true"]}, **kwargs)
            self.stack = stack
            with stack:
                bridge_pid = stack.processes["robot_bridge"].proc.pid
                with Bus(stack.bus_config()) as bus:
                    mon = self.monitor = ChaosMonitor(bus, stack.cell, self.bridge_cfg)
                    try:
                        self._wait_flowing(60.0)
                        self.progress(f"chaos: stack up (router {stack.endpoint}), injecting faults for {self.duration_s:.0f} s")
                        self._loop(rng, link, bridge_pid)
                    finally:
                        mon.close()
                codes = stack.stop()
            if codes.get("robot_bridge") != 0:
                mon.violate("bridge", f"robot_bridge exit code {codes.get('robot_bridge')} at the end (expected 0)")
        finally:
            if link is not None:
                link.delete()
            tmp.cleanup()
        self.faults = [_resolve(f) for f in self.faults]
        by_kind: dict[str, int] = {}
        for f in self.faults:
            by_kind[f["kind"]] = by_kind.get(f["kind"], 0) + 1
        rests = [c.rest_after_s for c in mon.checks if c.rest_after_s is not None]
        excess = [c.rest_after_s - c.physical_s for c in mon.checks if c.rest_after_s is not None]
        by_inv: dict[str, int] = {}
        for v in mon.violations:
            by_inv[v.invariant] = by_inv.get(v.invariant, 0) + 1
        return {
            "faults": len(self.faults),
            "by_kind": by_kind,
            "invariant_violations": len(mon.violations),
            "max_time_to_rest_ms": round(1e3 * max(rests), 1) if rests else None,
            "time_to_rest_ms": _summary([1e3 * r for r in rests]),
            "rest_bound_ms": _summary([1e3 * c.bound_s for c in mon.checks]),
            # time to rest minus (base + minimum braking time): the latency the slack must cover
            "rest_over_physical_ms": _summary([1e3 * e for e in excess]),
            "violations_by_invariant": by_inv,
            "violations": [{"invariant": v.invariant, "detail": v.detail} for v in mon.violations[:50]],
            "commands_seen": mon.commands,
            "states_seen": mon.states,
            "malformed_seen_during_floods": mon.bad_in_flood,
            "foreign_type_messages": {"by_key": mon.misrouted, "examples": mon.misrouted_examples},
            "seed": self.seed,
            "duration_s": self.duration_s,
            "slack_ms": SLACK_S * 1e3,
            "notes": self.notes,
            "fault_log": self.faults,
            "machine": machine_info(),
        }

    # -- the loop --------------------------------------------------------------------------
    def _loop(self, rng: random.Random, link: Any, bridge_pid: int) -> None:
        kinds = ["sigstop", "sigkill", "router_kill", "flood"] + (["link_cut"] if link is not None else [])
        t_end = time.monotonic() + self.duration_s
        while time.monotonic() < t_end:
            kind = rng.choice(kinds)
            t0 = time.monotonic()
            record = getattr(self, f"_fault_{kind}")(rng, link)
            record.update(kind=kind, t_s=round(t0 - (t_end - self.duration_s), 3))
            self.faults.append(record)
            self.progress(f"chaos: {len(self.faults):3d} {kind:11s} {record.get('target', '')} "
                          f"({record.get('duration_s', 0):.2f} s) violations so far {len(self.monitor.violations)}")
            self._check_bridge(bridge_pid)
            self._recover(rng)
            self._check_bridge(bridge_pid)

    def _check_bridge(self, pid: int) -> None:
        proc = self.stack.processes["robot_bridge"]
        if not proc.alive or proc.proc.pid != pid:
            self.monitor.violate("bridge", f"robot_bridge is not running (exit {proc.proc.poll()}):\n{proc.tail()}")
            raise RuntimeError("the robot bridge died: chaos run aborted")

    def _sleep_checking(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.monitor.poll_deadlines()
            time.sleep(min(0.02, left))

    def _wait_flowing(self, timeout: float) -> bool:
        """Until commands and states flow again and every process is up (False after ``timeout``)."""
        deadline = time.monotonic() + timeout
        start, states = self.monitor.commands, self.monitor.states
        while time.monotonic() < deadline:
            if (self.monitor.commands > start + 25 and self.monitor.states > states + 25
                    and all(p.alive for p in self.stack.processes.values())):
                return True
            time.sleep(0.05)
        return False

    def _recover(self, rng: random.Random) -> None:
        if not self._wait_flowing(30.0):
            self.notes.append(f"fault {len(self.faults)}: commands did not flow again within 30 s")
        self._sleep_checking(rng.uniform(1.0, 2.5))

    def _base(self, target: str) -> float:
        if target == "perception":
            return self.part_age_s + 1.0 / 250.0  # hard body-part age, then one safety cycle
        return float(self.bridge_cfg.watchdog_s)  # safety, link cut: the bridge's watchdog

    def _hold(self, target: str, rng: random.Random) -> float:
        """How long a 'gone' fault lasts: past the worst-case bound, so rest is really tested."""
        return self._base(target) + 0.55 + SLACK_S + rng.uniform(0.2, 1.0)  # 0.55 s: braking from top speed

    def _fault_sigstop(self, rng: random.Random, link: Any) -> dict:
        target = rng.choice(SERVICE_TARGETS)
        proc = self.stack.processes[target].proc
        hold = self._hold(target, rng)
        check = None
        proc.send_signal(signal.SIGSTOP)
        if target in GONE_TARGETS:
            check = self.monitor.begin_gone(f"sigstop {target}", self._base(target))
        try:
            self._sleep_checking(hold)
        finally:
            if check is not None:
                self.monitor.end_gone(check)
            proc.send_signal(signal.SIGCONT)
        return {"target": target, "duration_s": round(hold, 3), **_outcome(check)}

    def _fault_sigkill(self, rng: random.Random, link: Any) -> dict:
        target = rng.choice(SERVICE_TARGETS)
        sp = self.stack.processes[target]
        sp.kill()
        check = self.monitor.begin_gone(f"sigkill {target}", self._base(target)) if target in GONE_TARGETS else None
        t0 = time.monotonic()
        try:
            self._sleep_checking(self._hold(target, rng))
        finally:
            if check is not None:
                self.monitor.end_gone(check)
            sp.start(self.stack.env)
        return {"target": target, "duration_s": round(time.monotonic() - t0, 3), **_outcome(check)}

    def _fault_router_kill(self, rng: random.Random, link: Any) -> dict:
        q, dq, ddq = self.monitor.motion()
        rc = RouterCheck(q, dq, ddq, state_age_s=max(0.0, time.monotonic() - self.monitor.last_recv))
        with self.monitor._lock:
            known = self.monitor.last is not None
            self.monitor.router = rc if known else None  # no state yet: nothing to compare with
        self.stack.router.kill()
        t0 = time.monotonic()
        time.sleep(rng.uniform(0.5, 2.0))
        # Commands stamped before this instant cannot reach the bridge after the return (there
        # was no router); one stamped later may (the services reconnect before we see the
        # router's "listening" line).
        restart_wall_ns = time.time_ns()
        self.stack.start_router()
        rc.up_wall_ns = restart_wall_ns
        return {"target": "router", "duration_s": round(time.monotonic() - t0, 3)}

    def _fault_link_cut(self, rng: random.Random, link: Any) -> dict:
        hold = self._hold("safety", rng)
        link.cut()
        check = self.monitor.begin_gone("link_cut safety", self._base("safety"))
        try:
            self._sleep_checking(hold)
        finally:
            self.monitor.end_gone(check)
            link.restore()
        return {"target": "safety", "duration_s": round(hold, 3), **_outcome(check)}

    def _fault_flood(self, rng: random.Random, link: Any) -> dict:
        from shared.bus import Bus
        from shared.security.acl import grants
        from shared.wire import Keys

        keys = Keys(self.stack.cell)
        table = grants(self.stack.cell)
        key = rng.choice(sorted(keys.message_types))
        owner = next(i for i, g in table.items() if key in g.put and i not in ("replay", "router"))
        hold = rng.uniform(1.0, 2.0)
        junk = garbage_payloads(rng)
        rogue = rogue_messages(self.stack.cell, 20)
        sent = 0
        with Bus(self.stack.bus_config(identity=owner)) as own, \
                Bus(self.stack.bus_config(identity="perception")) as rp, \
                Bus(self.stack.bus_config(identity="controller")) as rc:
            rogues = {"perception": rp, "controller": rc}
            pub = own.publisher(key)
            self.monitor.flood_payloads.update(junk)
            end = time.monotonic() + hold
            i = 0
            while time.monotonic() < end:
                for _ in range(10):
                    pub.put(junk[i % len(junk)])
                    i += 1
                sent += 10
                if i % 200 == 0:  # ~10 Hz of rogue messages the ACL must drop
                    for who, bus in rogues.items():
                        k, p = rogue[who][(i // 200) % 20]
                        bus.put(k, p)
                self.monitor.poll_deadlines()
                time.sleep(0.005)
        return {"target": key.rsplit("/", 2)[-2] + "/" + key.rsplit("/", 1)[-1], "identity": owner,
                "payloads": sent, "duration_s": round(hold, 3)}


def _outcome(check: RestCheck | None) -> dict:
    """Filled in at the end of the run (late states may still resolve the check)."""
    return {} if check is None else {"_check": check}


def _resolve(record: dict) -> dict:
    check = record.pop("_check", None)
    if check is not None:
        record.update(bound_ms=round(check.bound_s * 1e3, 1), violated=check.violated,
                      rest_after_ms=None if check.rest_after_s is None else round(check.rest_after_s * 1e3, 1))
    return record


def _summary(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    a = np.asarray(values)
    return {"median": round(float(np.median(a)), 1), "p99": round(float(np.percentile(a, 99)), 1),
            "max": round(float(a.max()), 1), "n": int(a.size)}


def run_chaos(duration_s: float, seed: int = 0, scenario: str = "hard", netns: bool = True,
              progress: Callable[[str], Any] = print) -> dict[str, Any]:
    return Chaos(duration_s, seed, scenario, netns, progress).run()
