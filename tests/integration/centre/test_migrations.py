"""``rssi-centre db upgrade`` on an empty database gives exactly the models' schema."""

from __future__ import annotations

import asyncio

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect
from sqlalchemy.engine import Connection

from service.adapters.sql.migrate import current_revision, head_revision
from service.adapters.sql.models import Base
from service.adapters.sql.session import Database
from service.cli import main


def _inspect(database_url: str) -> tuple[str | None, list[object], set[str]]:
    async def run() -> tuple[str | None, list[object], set[str]]:
        database = Database(database_url)

        def look(connection: Connection) -> tuple[str | None, list[object], set[str]]:
            context = MigrationContext.configure(connection, opts={"compare_type": True})
            diff = compare_metadata(context, Base.metadata)
            return current_revision(connection), diff, set(inspect(connection).get_table_names())

        try:
            async with database.engine.connect() as connection:
                return await connection.run_sync(look)
        finally:
            await database.dispose()

    return asyncio.run(run())


def test_db_upgrade_builds_the_models_schema(
    database_url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["db", "upgrade", "--database-url", database_url, "--log-level", "warning"]) == 0
    assert f"revision {head_revision()}" in capsys.readouterr().out
    revision, diff, tables = _inspect(database_url)
    assert revision == head_revision() == "0001"
    assert diff == []
    assert {"roads", "aps", "subgrids", "calibrations", "fixes", "alembic_version"} <= tables
    # Upgrading again is a no-op.
    assert main(["db", "upgrade", "--database-url", database_url, "--log-level", "warning"]) == 0
    assert _inspect(database_url)[0] == "0001"


def test_db_upgrade_reports_an_unreachable_database(capsys: pytest.CaptureFixture[str]) -> None:
    url = "postgresql://nobody@127.0.0.1:9/none"
    assert main(["db", "upgrade", "--database-url", url, "--database-timeout-s", "1"]) == 1
    assert "database upgrade failed" in capsys.readouterr().err
