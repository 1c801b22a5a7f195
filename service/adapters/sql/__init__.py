"""The SQL adapter: schema, async engine and sessions, migrations, repository functions."""
