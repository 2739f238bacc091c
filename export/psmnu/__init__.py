"""PSMNU: PSMNet with per-pixel uncertainty (offline half: model, training, ONNX export).

torch lives only in this package; the runtime (``hrstereo``) never imports it.
"""
__version__ = "0.1.0"
