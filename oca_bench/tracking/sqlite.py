"""Whether an MLflow store's SQLite file can be read, with nothing but :mod:`sqlite3`: the config
schema asks it before any work, so a usage error never waits for MLflow's import."""

from __future__ import annotations

import os
from pathlib import Path


def store_problem(db: str | os.PathLike, timeout: float = 30) -> str | None:
    """What is wrong with the SQLite file of an MLflow store, or None: an absent file is fine
    (a run creates it), one SQLite cannot read as a database is not (``file is not a
    database``, ``database disk image is malformed``); a store another process holds locked
    past ``timeout`` seconds is not called corrupt. Opened read-only: nothing is written."""
    import sqlite3

    path = Path(db)
    if not path.is_file():
        return None
    try:
        con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True, timeout=timeout)
        try:
            con.execute("SELECT count(*) FROM sqlite_master").fetchone()
        finally:
            con.close()
    except sqlite3.DatabaseError as e:
        if type(e) is not sqlite3.DatabaseError:  # locked, busy, no permission: not corrupt
            return None
        return (
            f"{path} is not a readable MLflow store (SQLite: {e}); move it aside to start a "
            "new store"
        )
    return None
