"""Fixtures of the service tests."""

from __future__ import annotations

import pytest

from rpb_opt.service.testing import PostgresCluster


@pytest.fixture(scope="module")
def pg():
    cluster = PostgresCluster().start()  # fails (never skips) without PostgreSQL
    try:
        yield cluster
    finally:
        cluster.stop()
