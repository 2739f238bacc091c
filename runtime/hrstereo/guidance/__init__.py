"""Sources of the guide (y, sigma) that SGBMP searches around."""
from .base import LowResGuide, resize_scaled
from .coarse import CoarseGuide
from .fixed import FixedGuide
from .fused import FusedGuide, full_resolution, fuse
from .onnx_guide import DEFAULT_MODEL, OnnxGuide, available_providers
from .registry import DEFAULT_GUIDE, FALLBACK_GUIDE, GUIDES, make_guide
from .simulated import simulated_guide

__all__ = ["CoarseGuide", "DEFAULT_GUIDE", "DEFAULT_MODEL", "FALLBACK_GUIDE", "FixedGuide", "FusedGuide", "GUIDES",
           "LowResGuide", "OnnxGuide", "available_providers", "full_resolution", "fuse",
           "make_guide", "resize_scaled", "simulated_guide"]
