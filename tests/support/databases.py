"""Databases of a test's own, copied from one migrated once."""

import sqlite3
from pathlib import Path


def copy_sqlite(template: Path, target: Path) -> str:
    """A copy of the template database at ``target``, as a URL."""
    source, copy = sqlite3.connect(template), sqlite3.connect(target)
    try:
        source.backup(copy)
    finally:
        source.close()
        copy.close()
    return f"sqlite:///{target}"
