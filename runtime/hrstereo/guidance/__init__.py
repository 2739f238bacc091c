"""Sources of the guide (y, sigma) that SGBMP searches around."""
from .simulated import simulated_guide

__all__ = ["simulated_guide"]
