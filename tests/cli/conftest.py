"""Fixtures shared by the command-line tests."""

import pytest
from epochs_support import simulate_epochs


@pytest.fixture(scope="session")
def epochs(tmp_path_factory):
    """generic-small: ref, e2, e3, old-result (e2), new-result (e3), old.csv, new.csv.

    Shared by the tests: a test that changes one copies it first.
    """
    return simulate_epochs(tmp_path_factory.mktemp("epochs"))
