"""Golden vectors: the checked-in bytes are the format.

If one of these fails, the encoding changed. That must be a decision, not an accident: bump
SCHEMA_VERSION, keep the old decoder if deployed services still send the old version, and
write the new vectors into a new ``tests/vectors/wire_v<N>/`` (see docs/wire.md).
"""

from __future__ import annotations

import json
from pathlib import Path

import msgpack
import pytest

from shared.wire import MESSAGE_TYPES, SCHEMA_VERSION, decode, encode, to_wire
from shared.wire.vectors import VECTOR_DIR_NAME, example_messages, vector_files, write_vectors

VECTORS = Path(__file__).resolve().parents[1] / "vectors" / VECTOR_DIR_NAME
EXAMPLES = example_messages()


def _json(value: object) -> object:
    return json.loads(json.dumps(value))  # as JSON sees it: int map keys become strings


def test_vector_directory_matches_schema_version() -> None:
    assert VECTOR_DIR_NAME == f"wire_v{SCHEMA_VERSION}"
    assert VECTORS.is_dir(), f"missing {VECTORS}"


def test_every_message_type_has_a_vector() -> None:
    assert {type(m) for m in EXAMPLES.values()} == set(MESSAGE_TYPES.values())


def test_no_stray_or_missing_files() -> None:
    expected = {f"{name}.{ext}" for name in EXAMPLES for ext in ("msgpack", "json")}
    assert {p.name for p in VECTORS.iterdir()} == expected


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_encoding_gives_the_checked_in_bytes(name: str) -> None:
    golden = (VECTORS / f"{name}.msgpack").read_bytes()
    assert encode(EXAMPLES[name]) == golden, (
        f"wire format of {name!r} changed: if intended, bump SCHEMA_VERSION and add new vectors"
    )


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_decoding_the_checked_in_bytes_gives_the_values(name: str) -> None:
    golden = (VECTORS / f"{name}.msgpack").read_bytes()
    doc = json.loads((VECTORS / f"{name}.json").read_text())
    msg = decode(golden)
    assert msg == EXAMPLES[name]
    assert type(msg).__name__ == doc["class"] and doc["name"] == name
    assert _json(to_wire(msg)) == doc["wire"]
    # Any plain msgpack reader sees the same map (what other languages rely on).
    raw = msgpack.unpackb(golden, strict_map_key=False)
    assert _json(raw) == doc["wire"]
    assert list(raw) == list(doc["wire"])  # field order too


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_json_files_are_exactly_what_the_generator_writes(name: str) -> None:
    files = vector_files(name, EXAMPLES[name])
    assert (VECTORS / f"{name}.json").read_bytes() == files[f"{name}.json"]


def test_write_vectors_reproduces_the_directory(tmp_path: Path) -> None:
    written = write_vectors(tmp_path)
    assert len(written) == 2 * len(EXAMPLES)
    for p in written:
        assert p.read_bytes() == (VECTORS / p.name).read_bytes(), p.name


def test_write_vectors_refuses_to_overwrite_changed_files_unless_forced(tmp_path: Path) -> None:
    write_vectors(tmp_path)
    (tmp_path / "robot_state.msgpack").write_bytes(b"old format")
    with pytest.raises(FileExistsError, match="robot_state.msgpack"):
        write_vectors(tmp_path, force=False)
    assert (tmp_path / "robot_state.msgpack").read_bytes() == b"old format"
    write_vectors(tmp_path, force=True)
    assert (tmp_path / "robot_state.msgpack").read_bytes() == (VECTORS / "robot_state.msgpack").read_bytes()


def test_schema_v1_is_rejected_with_a_clear_error() -> None:
    """A v1 peer (the previous release) is refused by name, never misread as v2."""
    from shared.wire import SchemaVersionError

    v1 = (VECTORS.parent / "wire_v1" / "robot_state.msgpack").read_bytes()
    with pytest.raises(SchemaVersionError) as err:
        decode(v1)
    assert "schema" in str(err.value) and "1" in str(err.value) and str(SCHEMA_VERSION) in str(err.value)
