"""The corpus of broken scenario files: each is refused with one ScenarioError naming its key.

Every file in ``tests/data/scenarios/broken/`` -- and the two in ``tests/data/scenarios/``
that other tests name by that path -- starts with ``# expect: <key>``: the dotted scenario
key (or ``scenario`` for the file as a whole) that the message must name first, right
after the file's path: ``<path>: <key>: ...``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from netsusp_core.errors import ScenarioError
from netsusp_core.scenario import load_scenario

DATA = Path(__file__).parent / "data" / "scenarios"
BROKEN = DATA / "broken"
FILES = sorted([*BROKEN.glob("*.toml"), *DATA.glob("*.toml")])


def expected_key(path: Path) -> str:
    """The key of the file's ``# expect:`` line (its first line, read as bytes: a file
    of the corpus need not be UTF-8)."""
    first = path.read_bytes().split(b"\n", 1)[0].decode("ascii")
    prefix = "# expect: "
    assert first.startswith(prefix), f"{path.name}: first line must be '{prefix}<key>'"
    return first[len(prefix):].strip()


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_refused_naming_the_key(path: Path) -> None:
    key = expected_key(path)
    with pytest.raises(ScenarioError) as info:  # any other exception fails the test
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {key}:"), message
    assert "\n" not in message and isinstance(info.value, ValueError)


def test_the_corpus_is_large_enough() -> None:
    assert len(FILES) >= 150
