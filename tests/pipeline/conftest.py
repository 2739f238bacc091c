"""Fixtures of the pipeline tests (the tiny models are built in conftest_models.py)."""
import pytest
from conftest_models import build_model  # pytest puts this folder on sys.path (rootdir-less tests)


@pytest.fixture
def tiny_model(tmp_path):
    """Factory: ``tiny_model(**kw)`` -> path of a fresh model."""
    count = [0]

    def make(**kw):
        count[0] += 1
        return build_model(tmp_path / f"tiny{count[0]}.onnx", **kw)
    return make
