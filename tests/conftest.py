"""Shared fixtures."""

import pathlib

import pytest

_REPO = pathlib.Path(__file__).resolve().parent.parent
_SHARED_DATA = _REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data():
    """The real stereo data at ``../shared/data``; skips the test where it is absent."""
    if not _SHARED_DATA.is_dir():
        pytest.skip(f"real stereo data not found at {_SHARED_DATA} (see its README.md)")
    return _SHARED_DATA


@pytest.fixture(scope="session")
def middlebury_q(shared_data):
    """MiddEval3 trainingQ; skips where it is absent."""
    path = shared_data / "MiddEval3" / "trainingQ"
    if not path.is_dir():
        pytest.skip(f"Middlebury trainingQ not found at {path}")
    return path
