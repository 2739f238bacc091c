"""Cameras from configuration tables such as the service's ``[camera.left]``.

Each backend takes its own keys; an unknown key is an error naming the keys it takes, so a typo
("serail") never silently opens the wrong camera.
"""
from __future__ import annotations

from ..errors import ConfigError
from .base import Camera

__all__ = ["make_camera", "open_camera", "BACKEND_KEYS"]

#: The keys each backend takes besides ``backend`` (the constructor's parameter names).
BACKEND_KEYS = {
    "pylon": ("serial", "index", "nodes", "feature_file", "max_buffers"),
    "harvesters": ("serial", "index", "cti", "nodes", "num_buffers"),
    "opencv": ("device", "width", "height", "fps", "fourcc", "api"),
    "replay": ("path", "side", "pattern", "loop", "rate_hz"),
}


def _backend_class(backend):
    # imported on demand: each backend module is cheap, but only one is needed
    if backend == "pylon":
        from .pylon import PylonCamera
        return PylonCamera
    if backend == "harvesters":
        from .harvesters import HarvestersCamera
        return HarvestersCamera
    if backend == "opencv":
        from .opencv import OpenCVCamera
        return OpenCVCamera
    from .replay import ReplayCamera
    return ReplayCamera


def make_camera(spec: dict, *, side: str | None = None) -> Camera:
    """Build (not open) the camera a configuration table describes.

    Parameters
    ----------
    spec : dict
        ``{"backend": "pylon" | "harvesters" | "opencv" | "replay", ...}`` with the keys of
        :data:`BACKEND_KEYS`, e.g. ``{"backend": "pylon", "serial": "40000001"}`` or
        ``{"backend": "replay", "path": "/data/survey"}``.
    side : {"left", "right"}, optional
        Which half of the rig the table is for; the replay backend's default ``side``.

    Returns
    -------
    Camera

    Raises
    ------
    ConfigError
        Unknown backend, unknown key, or a value the backend rejects (the message says which).
    """
    if not isinstance(spec, dict):
        raise ConfigError(f"a camera is configured by a table, got {type(spec).__name__}")
    where = f"[camera.{side}]" if side else "camera"
    backend = spec.get("backend")
    if backend not in BACKEND_KEYS:
        raise ConfigError(f"{where} backend must be one of {', '.join(BACKEND_KEYS)}, "
                          f"got {backend!r}")
    kwargs = {k: v for k, v in spec.items() if k != "backend"}
    unknown = sorted(set(kwargs) - set(BACKEND_KEYS[backend]))
    if unknown:
        raise ConfigError(f"{where}: invalid field {unknown[0]!r} for backend {backend!r}; it "
                          f"takes {', '.join(BACKEND_KEYS[backend])}")
    if backend in ("pylon", "harvesters") and isinstance(kwargs.get("serial"), int):
        kwargs["serial"] = str(kwargs["serial"])  # serial = 40000001 written without quotes
    if backend == "replay":
        kwargs.setdefault("side", side)
        if kwargs["side"] is None:
            raise ConfigError(f"{where}: a replay camera needs side = 'left' or 'right'")
        if "path" not in kwargs:
            raise ConfigError(f"{where}: a replay camera needs the path of the recorded folder")
    try:
        return _backend_class(backend)(**kwargs)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where} ({backend}): {e}") from e


def open_camera(spec: dict, *, side: str | None = None) -> Camera:
    """:func:`make_camera`, then open it; CameraError (one clear message) if it cannot be."""
    camera = make_camera(spec, side=side)
    camera.open()
    return camera
