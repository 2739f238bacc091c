"""Sources of the guide (y, sigma) that SGBMP searches around."""
from .fixed import FixedGuide
from .onnx_guide import DEFAULT_MODEL, LowResGuide, OnnxGuide, available_providers
from .simulated import simulated_guide

__all__ = ["DEFAULT_MODEL", "FixedGuide", "LowResGuide", "OnnxGuide", "available_providers",
           "simulated_guide"]
