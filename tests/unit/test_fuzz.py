"""Fuzzing every decoder (issue 11): CI runs 10,000 inputs per decoder; the 100,000-input run
is ``python -m shared.wire.fuzz --inputs 100000`` (results in docs/wire.md)."""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shared.wire import WireError, decode
from shared.wire.fuzz import _non_finite, decoders, fuzz
from shared.wire.vectors import example_messages

N = int(os.environ.get("HCBF_FUZZ_INPUTS", "10000"))


@pytest.mark.parametrize("name", decoders())
def test_mutation_fuzz(name):
    result = fuzz(name, N, seed=1)
    assert result["inputs"] == N and result["rejected"] > 0


def test_fuzz_catches_a_non_finite_accept():
    # The checker itself must see NaN anywhere in a message.
    import dataclasses

    import numpy as np

    msg = example_messages()["robot_state"]
    assert not _non_finite(msg)
    assert _non_finite(dataclasses.replace(msg, q=np.full(7, np.nan)))


_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=20)
    | st.binary(max_size=20),
    lambda children: st.lists(children, max_size=8) | st.dictionaries(st.text(max_size=10), children, max_size=8),
    max_leaves=30,
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(decoders()), field=st.integers(0, 40), value=_values)
def test_structured_field_replacement(name, field, value):
    import msgpack

    from shared.wire.codec import to_wire

    d = to_wire(example_messages()[name])
    key = list(d)[field % len(d)]
    d[key] = value
    try:
        payload = msgpack.packb(d, use_bin_type=True)
    except (OverflowError, TypeError, ValueError):
        return
    try:
        msg = decode(payload, type(example_messages()[name]))
    except WireError:
        return
    assert not _non_finite(msg)
