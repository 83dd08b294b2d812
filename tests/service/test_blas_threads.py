"""The service runs NumPy's and SciPy's BLAS on the threads RFIDLOC_BLAS_THREADS gives (1 by
default) while its lifespan runs, and puts the process's limits back when it stops."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from threadpoolctl import threadpool_limits

from rfidloc.service.app import blas_threads, create_app
from rfidloc.service.settings import ServiceSettings


async def _during_lifespan(settings: ServiceSettings) -> dict[str, int]:
    app = create_app(settings)
    async with app.router.lifespan_context(app):
        return blas_threads()


@pytest.mark.parametrize("told", [None, 0])
def test_the_lifespan_limits_blas_to_one_thread_by_default(
    tmp_path: Path, told: int | None
) -> None:
    with threadpool_limits(limits=2, user_api="blas"):  # what OpenBLAS takes on a 2-core host
        before = blas_threads()
        if not before or set(before.values()) != {2}:
            pytest.skip(f"this process's BLAS cannot be set to 2 threads: {before}")
        extra = {} if told is None else {"blas_threads": told}
        settings = ServiceSettings(zenoh_enabled=False, db_path=tmp_path / "db.sqlite3", **extra)
        during = asyncio.run(_during_lifespan(settings))
        assert during.keys() == before.keys()
        assert set(during.values()) == ({1} if told is None else {2})
        assert blas_threads() == before  # put back when the service stopped
