"""Suite-wide collection rules."""

from __future__ import annotations

import re

import pytest

# pytest-xdist (the README's test command) requires every worker to collect the same test ids:
# an id holding an object's address (``ids=repr`` on objects without a repr) differs per process
_ADDRESS = re.compile(r" at 0x[0-9a-f]+")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    unstable = [item.nodeid for item in items if _ADDRESS.search(item.nodeid)]
    if unstable:
        raise pytest.UsageError(
            f"{len(unstable)} test ids hold a memory address, so pytest-xdist workers would "
            f"collect different tests (first: {unstable[0]}); give the parametrisation ids="
        )
