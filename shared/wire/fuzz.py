"""Fuzz every decoder: only ``WireError`` may escape, nothing non-finite is ever accepted.

::

    python -m shared.wire.fuzz --inputs 100000 [--seed 0] [--json OUT]   # documented full run
    (CI runs 10,000 per decoder: tests/unit/test_fuzz.py)

Inputs per decoder (one per message type, ``decode(payload, cls)``): mutations of its golden
vectors (bit flips, byte overwrites, truncation, duplication, splices with other vectors),
re-packed maps with one field replaced by a hostile value (NaN, inf, huge ints, wrong types,
deep nesting, long strings, wrong lengths) and random bytes. Each accepted message is checked
for non-finite floats in every field.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Iterator
from typing import Any

import msgpack
import numpy as np

from . import WireError, decode
from .codec import to_wire
from .vectors import example_messages

HOSTILE: list[Any] = [
    float("nan"), float("inf"), -float("inf"), 1e308 * 10, 2**63, -(2**63) - 1, 2**64, True, None, "", "x" * 5000,
    b"\x00" * 10, [], {}, [float("nan")] * 7, [[0.0] * 3] * 300, [0.0] * 1000, {"a": {"b": {"c": {}}}},
    [[[[[[[[[[[]]]]]]]]]]], -1, 0, 1e-320, "nan", [None] * 7,
]


def _non_finite(x: Any) -> bool:
    if isinstance(x, float):
        return not math.isfinite(x)
    if isinstance(x, np.ndarray):
        return x.dtype.kind == "f" and not np.isfinite(x).all()
    if isinstance(x, dict):
        return any(_non_finite(v) for v in x.values()) or any(_non_finite(k) for k in x)
    if isinstance(x, (list, tuple)):
        return any(_non_finite(v) for v in x)
    if hasattr(x, "__dataclass_fields__"):
        return any(_non_finite(getattr(x, f)) for f in x.__dataclass_fields__)
    return False


def inputs(cls_name: str, n: int, seed: int) -> Iterator[bytes]:
    """``n`` fuzz payloads for the decoder of message ``cls_name`` (an example_messages key)."""
    rng = np.random.default_rng(seed)
    examples = example_messages()
    base = examples[cls_name]
    wire = to_wire(base)
    seed_bytes = msgpack.packb(wire, use_bin_type=True)
    others = [msgpack.packb(to_wire(m), use_bin_type=True) for m in examples.values()]
    fields = list(wire)
    for i in range(n):
        kind = i % 6
        if kind == 0:  # bit flips
            b = bytearray(seed_bytes)
            for _ in range(int(rng.integers(1, 6))):
                j = int(rng.integers(len(b)))
                b[j] ^= 1 << int(rng.integers(8))
            yield bytes(b)
        elif kind == 1:  # byte overwrites
            b = bytearray(seed_bytes)
            for _ in range(int(rng.integers(1, 4))):
                b[int(rng.integers(len(b)))] = int(rng.integers(256))
            yield bytes(b)
        elif kind == 2:  # truncation / duplication / splice
            cut = int(rng.integers(len(seed_bytes) + 1))
            other = others[int(rng.integers(len(others)))]
            choice = int(rng.integers(3))
            yield seed_bytes[:cut] if choice == 0 else (seed_bytes + seed_bytes[:cut] if choice == 1 else seed_bytes[:cut] + other[cut:])
        elif kind in (3, 4):  # one field hostile (or removed / an extra field)
            d = dict(wire)
            f = fields[int(rng.integers(len(fields)))]
            r = int(rng.integers(12))
            if r == 0:
                d.pop(f)
            elif r == 1:
                d["extra_" + str(i)] = HOSTILE[int(rng.integers(len(HOSTILE)))]
            elif isinstance(d[f], list) and d[f] and r < 6:
                lst = list(d[f])
                lst[int(rng.integers(len(lst)))] = HOSTILE[int(rng.integers(len(HOSTILE)))]
                d[f] = lst
            else:
                d[f] = HOSTILE[int(rng.integers(len(HOSTILE)))]
            try:
                yield msgpack.packb(d, use_bin_type=True)
            except (OverflowError, TypeError, ValueError):
                yield seed_bytes
        else:  # random bytes
            yield rng.bytes(int(rng.integers(0, 256)))


def fuzz(cls_name: str, n: int, seed: int = 0) -> dict[str, int]:
    """Run ``n`` inputs; raises AssertionError on an escaped exception or a non-finite accept."""
    cls = type(example_messages()[cls_name])
    accepted = rejected = 0
    for payload in inputs(cls_name, n, seed):
        try:
            msg = decode(payload, cls)
        except WireError:
            rejected += 1
            continue
        except Exception as exc:  # noqa: BLE001 - the finding
            raise AssertionError(f"{cls_name}: {type(exc).__name__} escaped for payload {payload[:80]!r}: {exc}") from exc
        if _non_finite(msg):
            raise AssertionError(f"{cls_name}: accepted a non-finite value: {payload[:80]!r}")
        accepted += 1
    return {"inputs": n, "accepted": accepted, "rejected": rejected}


def decoders() -> list[str]:
    """One example per message type (the decoders to fuzz)."""
    seen: dict[type, str] = {}
    for name, msg in example_messages().items():
        seen.setdefault(type(msg), name)
    return list(seen.values())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m shared.wire.fuzz", description=__doc__.splitlines()[0])
    p.add_argument("--inputs", type=int, default=100_000, help="inputs per decoder (default 100000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", dest="json_out", default=None)
    args = p.parse_args(argv)
    out: dict[str, Any] = {"seed": args.seed, "decoders": {}}
    t0 = time.monotonic()
    for name in decoders():
        out["decoders"][name] = fuzz(name, args.inputs, args.seed)
        print(f"{name}: {out['decoders'][name]}", file=sys.stderr, flush=True)
    out["seconds"] = round(time.monotonic() - t0, 1)
    text = json.dumps(out, indent=2)
    if args.json_out:
        with open(args.json_out, "w") as f:
            f.write(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
