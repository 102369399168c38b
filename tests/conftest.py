"""Session fixtures shared by several test files."""

import pytest
from scan_fixture import small_scan


@pytest.fixture(scope="session")
def small_scan_result(tmp_path_factory):
    """The short end-to-end scan (``scan_fixture.SMALL``), run once per session."""
    return small_scan(tmp_path_factory)
