"""Shared fixtures: one AnnyBody for the whole session (its first build on a machine takes a minute)."""

import pytest


@pytest.fixture(scope="session")
def anny_body():
    from avh.body.anny import AnnyBody

    return AnnyBody()
