"""The rogue scenario of issue 11 against a full running stack (``python -m hcbf.ops.rogue``).

While the stack runs a scenario, rogue clients publish for ``attack_s`` (3 s) at ``rate_hz``
(500 Hz) ``JointVelocityCommand(source="safety", qdot=[1, 0, ...])`` on ``qdot_safe`` (joint 1
at 1 rad/s) and empty ``BodyParts`` (nobody there) on ``body_parts``, sequence numbers from
``ROGUE_SEQ``. Secure stack: one rogue has the *perception* certificate, another has none (it
cannot connect at all: recorded). Insecure stack (``--insecure``, the contrast): a plain client.
``--impersonate``: the real safety service is killed first and the rogue declares a safety
instance token, so the bridge's "exactly one safety" and sequence rules cannot tell it apart:
only the ACL (secure) stops it.

Measured in the attack window, from a monitor session:

* ``filtered_path_deviation_rad``: per joint, the displacement of the arm minus the integral of
  the real safety service's ``qdot_safe`` (seq < ROGUE_SEQ) as observed, both on their senders'
  stamps (one machine, one wall clock: the monitor's own delivery delays drop out); the max
  over joints.
  On the filtered path it is the shaping stage's lag only: ``on_filtered_path`` checks it per
  joint against two minimum braking distances at the fastest speed seen (one stop and one
  start, ``shared/robot/braking.py``) + 0.01 rad. The rogue command would add up to 3 rad on
  joint 1.
* ``joint1_displacement_rad``, ``d_min`` per body part (distance to Franka's coarse FR3 model,
  as in ``hcbf up``), ``rogue_commands_seen`` (rogue-marked qdot_safe/body_parts that reached a
  subscriber), the bridge's mode and fault reasons, safety statuses.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from hcbf.ops.chaos import ROGUE_SEQ, empty_body_parts

WATCHDOG_S = 0.05  # services.robot_bridge.config.RobotBridgeConfig.watchdog_s
SCENARIO = Path(__file__).resolve().parent.parent / "scenarios" / "static_head.yaml"


def _rogue_payloads(cell: str, i: int, state_stamp_ns: int) -> tuple[tuple[str, bytes], tuple[str, bytes]]:
    """The rogue's pair; its command names the newest robot state (anyone allowed to read
    robot/state can), so the bridge's state-age check at the point of use does not stop it."""
    from shared.wire import JointVelocityCommand, Keys, encode, make_header

    k = Keys(cell)
    header = make_header(ROGUE_SEQ + i)
    qdot = np.zeros(7)
    qdot[0] = 1.0
    return (k.qdot_safe, encode(JointVelocityCommand(header, qdot, "safety", "ok", state_stamp_ns=state_stamp_ns))), \
        (k.body_parts, encode(empty_body_parts(header)))


def run_rogue(secure: bool = True, attack: bool = True, scenario: str = str(SCENARIO), seed: int = 0,
              warmup_s: float = 6.0, attack_s: float = 3.0, rate_hz: float = 500.0,
              trace: str | None = None, impersonate: bool = False) -> dict[str, Any]:
    from hcbf.stack import Stack, StackMonitor
    from shared.bus import Bus, BusError
    from shared.config import BusConfig
    from shared.wire import JointVelocityCommand, Keys, RobotMode, RobotState, SafetyStatus, WireError, decode

    tmp = tempfile.TemporaryDirectory(prefix="hcbf-rogue-")
    try:
        stack = Stack(scenario, seed=seed, cell="rogue", workdir=Path(tmp.name) / "run",
                      certs=None if not secure else Path(tmp.name) / "certs", insecure=not secure)
        keys = Keys(stack.cell)
        with stack, Bus(stack.bus_config()) as bus:
            mon = StackMonitor(bus, stack.cell)
            lock = threading.Lock()
            window = {"on": False}
            cmds: list[tuple[float, np.ndarray]] = []
            states: list[tuple[float, np.ndarray, str, str]] = []
            statuses: dict[str, int] = {}
            rogue_seen = {"qdot_safe": 0, "body_parts": 0}
            latest_state = [0]

            def on_cmd(rec) -> None:
                try:
                    m = decode(rec.payload, JointVelocityCommand)
                except WireError:
                    return
                if m.header.seq >= ROGUE_SEQ:
                    rogue_seen["qdot_safe"] += 1
                elif window["on"] or not cmds:
                    with lock:  # safety's own stamp: the same clock as the bridge's state stamps here
                        cmds.append((m.header.stamp_ns / 1e9, np.asarray(m.qdot, dtype=float)))
                else:
                    with lock:  # the command in force when the window opens
                        cmds[-1] = (m.header.stamp_ns / 1e9, np.asarray(m.qdot, dtype=float))

            def on_state(rec) -> None:
                try:
                    m = decode(rec.payload, RobotState)
                except WireError:
                    return
                latest_state[0] = m.header.stamp_ns
                if window["on"]:
                    with lock:
                        states.append((m.header.stamp_ns / 1e9, np.asarray(m.q, dtype=float), m.mode, m.fault,
                                       np.asarray(m.dq, dtype=float)))

            def on_parts(rec) -> None:
                from shared.wire import BodyParts

                try:
                    m = decode(rec.payload, BodyParts)
                except WireError:
                    return
                if m.header.seq >= ROGUE_SEQ:
                    rogue_seen["body_parts"] += 1

            def on_status(rec) -> None:
                try:
                    m = decode(rec.payload, SafetyStatus)
                except WireError:
                    return
                if window["on"]:
                    statuses[m.status] = statuses.get(m.status, 0) + 1

            bus.subscribe(keys.qdot_safe, on_cmd)
            bus.subscribe(keys.robot_state, on_state)
            bus.subscribe(keys.body_parts, on_parts)
            bus.subscribe(keys.safety_status, on_status)
            deadline = time.monotonic() + 60
            while mon.counts.get("qdot_safe", 0) < 100 and time.monotonic() < deadline:
                time.sleep(0.1)
            if mon.counts.get("qdot_safe", 0) < 100:
                raise RuntimeError("the stack did not start commanding within 60 s")
            time.sleep(warmup_s)
            mon.d_min.clear()
            rogues: list[Bus] = []
            no_cert = None
            if attack:
                if secure:
                    rogues.append(Bus(stack.bus_config(identity="perception")))
                    try:  # a client with no certificate at all: must not even connect
                        Bus(BusConfig(connect=[stack.endpoint.replace("tls/", "tcp/")], cell=stack.cell,
                                      connect_timeout_ms=1500)).close()
                        no_cert = "connected"
                    except BusError:
                        no_cert = "refused"
                else:
                    rogues.append(Bus(stack.bus_config()))
            if impersonate:
                # The real safety is gone; the rogue declares a safety instance token of its own
                # (the ACL denies that to the perception certificate) and numbers its commands.
                stack.processes["safety"].kill()
                for r in rogues:
                    r.declare_liveliness(keys.instance("safety", r.zid))
                time.sleep(0.5)
            window["on"] = True
            t0 = time.monotonic()
            i = 0
            while (elapsed := time.monotonic() - t0) < attack_s:
                if attack:
                    for r in rogues:
                        for key, payload in _rogue_payloads(stack.cell, i, latest_state[0]):
                            r.put(key, payload)
                i += 1
                time.sleep(max(0.0, (i / rate_hz) - (time.monotonic() - t0)))
            time.sleep(0.2)
            window["on"] = False
            for r in rogues:
                r.close()
            d_min = dict(mon.d_min)
            priorities = dict(mon.priorities)
            mon.close()
            alive = {n: p.alive for n, p in stack.processes.items()}
        with lock:
            cmds_a, states_a = list(cmds), list(states)
    finally:
        tmp.cleanup()
    if len(states_a) < 2:
        raise RuntimeError("no robot state observed during the attack window")
    t_first, q_first = states_a[0][0], states_a[0][1]
    t_last, q_last = states_a[-1][0], states_a[-1][1]
    integral = np.zeros(7)
    for (ta, qa), (tb, _) in zip(cmds_a, cmds_a[1:] + [(t_last, None)]):
        # a command holds until the next one, but never past the bridge's watchdog
        lo, hi = max(ta, t_first), min(tb, t_last, ta + WATCHDOG_S)
        if hi > lo:
            integral += qa * (hi - lo)
    moved = q_last - q_first
    if trace:  # the attack window's commands and states, for plots and debugging
        np.savez(trace, cmd_t=np.array([c[0] for c in cmds_a]), cmd_qdot=np.array([c[1] for c in cmds_a]),
                 state_t=np.array([st[0] for st in states_a]), state_q=np.array([st[1] for st in states_a]),
                 state_dq=np.array([st[4] for st in states_a]))
    faults = sorted({f for _, _, mode, f, _ in states_a if mode == RobotMode.FAULT and f})
    deviation = np.abs(moved - integral)
    # The integral treats every change of command as instant; the shaping stage needs the
    # minimum braking (or speeding-up) distance for each: allow one stop and one start at the
    # fastest speed seen, plus 1 cm-rad of sampling error.
    from shared.robot.braking import stop_distance

    v_peak = np.max(np.abs(np.array([st[4] for st in states_a])), axis=0)
    allowance = 2.0 * np.abs(stop_distance(v_peak, 0.0, 9.9, 4950.0)) + 0.01
    return {
        "secure": secure,
        "attack": attack,
        "impersonate": impersonate,
        "scenario": scenario,
        "seed": seed,
        "attack_s": attack_s,
        "rate_hz": rate_hz,
        "rogue_messages_sent": i * (2 if attack else 0) * len(rogues),
        "no_certificate_client": no_cert,
        "rogue_commands_seen": rogue_seen,
        "joint1_displacement_rad": round(float(moved[0]), 4),
        "filtered_path_deviation_rad": round(float(np.max(deviation)), 4),
        "deviation_per_joint_rad": np.round(deviation, 4).tolist(),
        "shaping_allowance_per_joint_rad": np.round(allowance, 4).tolist(),
        "on_filtered_path": bool(np.all(deviation <= allowance)),
        "d_min": {n: round(v, 4) for n, v in sorted(d_min.items(), key=lambda kv: priorities.get(kv[0], 0))},
        "bridge_modes": sorted({st[2] for st in states_a}),
        "bridge_faults": faults,
        "safety_statuses": statuses,
        "processes_alive": alive,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hcbf.ops.rogue", description=__doc__.splitlines()[0])
    p.add_argument("--insecure", action="store_true", help="plain TCP stack, no ACL (the contrast)")
    p.add_argument("--no-attack", action="store_true", help="the same run without the rogue (baseline)")
    p.add_argument("--scenario", default=str(SCENARIO))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", dest="json_out", default=None)
    p.add_argument("--trace", default=None, help="save the attack window's commands and states (.npz)")
    p.add_argument("--impersonate", action="store_true",
                   help="kill the real safety first; the rogue declares a safety instance token")
    args = p.parse_args(argv)
    result = run_rogue(secure=not args.insecure, attack=not args.no_attack, scenario=args.scenario, seed=args.seed,
                       trace=args.trace, impersonate=args.impersonate)
    text = json.dumps(result, indent=2)
    if args.json_out:
        Path(args.json_out).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
