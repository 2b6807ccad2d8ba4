"""Micro-benchmark of the codec: ``python -m shared.wire.bench`` (median per call, in us).

Kept apart from the codec so importing ``shared.wire`` never pays for it; the numbers quoted in
the ``codec`` docstring come from here.
"""

from __future__ import annotations

import time

from .codec import decode, encode
from .messages import Message
from .vectors import example_messages, many_parts


def _median_us(fn, arg, n: int) -> float:  # type: ignore[no-untyped-def]
    ts = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        fn(arg)
        ts.append(time.perf_counter_ns() - t0)
    return sorted(ts)[n // 2] / 1000


def benchmark(repeat: int = 3000) -> dict[str, tuple[float, float, int]]:
    """Example name -> (encode us, decode us, payload bytes), medians over ``repeat`` calls."""
    cases: dict[str, Message] = dict(example_messages())
    cases["body_parts_256"] = many_parts(256)
    out = {}
    for name, msg in cases.items():
        data = encode(msg)
        n = max(50, repeat // 20) if name == "body_parts_256" else repeat
        for _ in range(100):  # warm up
            decode(encode(msg))
        out[name] = (_median_us(encode, msg, n), _median_us(decode, data, n), len(data))
    return out


def main() -> None:
    for name, (enc, dec, size) in benchmark().items():
        print(
            f"{name:20s} {size:6d} B  encode {enc:7.1f} us  decode {dec:7.1f} us  "
            f"round trip {enc + dec:7.1f} us"
        )


if __name__ == "__main__":
    main()
