"""The cluster tests: a club's deployment on real servers (PostgreSQL, redis) and
real processes. Marked ``cluster``: the default suite leaves them out, ``make test``
runs them after it (``make test-cluster``)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "routes"))  # api_helpers


def pytest_collection_modifyitems(items):
    here = Path(__file__).parent
    for item in items:
        if here in Path(item.fspath).parents:
            item.add_marker(pytest.mark.cluster)
