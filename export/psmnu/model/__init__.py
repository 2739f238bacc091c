"""PSMNU model, split by block: feature, cost volume, hourglass, regression; assembled in psmnu.py."""
from .config import CONFIGS, ModelConfig, get_config
from .psmnu import PSMNU, build_model

__all__ = ["CONFIGS", "ModelConfig", "get_config", "PSMNU", "build_model"]
