"""Alembic environment: migrations run against the URL the service was given.

Replicas that start together on one PostgreSQL database all upgrade it at
start-up: a transaction-scoped advisory lock lets one migrate while the
others wait, then find the schema at head and do nothing.
"""

from __future__ import annotations

from alembic import context
from sqlalchemy import engine_from_config, pool, text

from service.store.models import Base

# pg_advisory_xact_lock's key for the migrations: any constant that no other lock uses.
MIGRATION_LOCK = 0x6865_6174  # "heat"

config = context.config
target_metadata = Base.metadata


def run_offline() -> None:
    context.configure(url=config.get_main_option("sqlalchemy.url"), target_metadata=target_metadata)
    with context.begin_transaction():
        context.run_migrations()


def run_online() -> None:
    engine = engine_from_config(
        config.get_section(config.config_ini_section, {}),
        prefix="sqlalchemy.",
        poolclass=pool.NullPool,
    )
    with engine.connect() as connection:
        context.configure(
            connection=connection, target_metadata=target_metadata, render_as_batch=True
        )
        with context.begin_transaction():
            if connection.dialect.name == "postgresql":
                connection.execute(
                    text("SELECT pg_advisory_xact_lock(:key)"), {"key": MIGRATION_LOCK}
                )
            context.run_migrations()


if context.is_offline_mode():
    run_offline()
else:
    run_online()
