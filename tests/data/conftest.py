"""Fixtures of the data tests."""
from __future__ import annotations

import pytest

from imavatar.morphable import HeadSpec

from data_helpers import make_ellipsoid_head


@pytest.fixture(scope="session")
def ellipsoid_head() -> HeadSpec:
    return make_ellipsoid_head()
