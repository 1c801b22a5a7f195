"""Fixtures of the centre's integration tests; helpers in ``centre_support.py`` beside this.

``database_url`` runs each test on SQLite (a file in the test's tmp_path) and on
PostgreSQL (a database of its own, created and dropped). When PostgreSQL is unreachable
the PostgreSQL runs skip, saying why; under CI (``CI=true``) they fail instead.

pytest runs with ``--import-mode=importlib``, which puts no test directory on
``sys.path``; this directory is added here so the test modules can import the helpers.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

_HERE = str(Path(__file__).parent)
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)

import centre_support  # noqa: E402


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def database_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """The URL of an empty database of the test's own, SQLite or PostgreSQL."""
    if request.param == "sqlite":
        yield f"sqlite+aiosqlite:///{tmp_path / 'centre.db'}"
        return
    reason = centre_support.postgres_unreachable()
    if reason is not None:
        if os.environ.get("CI") == "true":
            pytest.fail(f"{reason} (CI=true: PostgreSQL is required)")
        pytest.skip(reason)
    with centre_support.postgres_database() as url:
        yield url
