"""The service's TOML configuration: read, checked key by key, frozen.

Every table and key is documented in ``systemd/config.example.toml``. An unknown key or a bad
value raises one :class:`ConfigError` that names the file, the table and the key.
"""
from __future__ import annotations

import dataclasses
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

from ..camera.base import TRIGGER_ACTIVATIONS, TRIGGER_MODES
from ..camera.factory import BACKEND_KEYS
from ..camera.pairing import PAIRING_KEYS
from ..checks import check_choice, check_number
from ..errors import ConfigError, not_text

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10 (JetPack 6) reads TOML with the tomli backport
    import tomli as tomllib

__all__ = ["Config", "ServiceSection", "DiskSection", "TriggerSection", "CameraSection",
           "PipelineSection", "load_config", "parse_size"]

_SIZE = re.compile(r"^\s*([0-9]*\.?[0-9]+)\s*([KMGT]i?B|B)?\s*$", re.IGNORECASE)
_UNITS = {"b": 1, "kb": 10**3, "mb": 10**6, "gb": 10**9, "tb": 10**12,
          "kib": 2**10, "mib": 2**20, "gib": 2**30, "tib": 2**40}
QUEUE_POLICIES = ("newest-first", "oldest-first")
RAW_FORMATS = ("png", "tiff")
BACKENDS = tuple(BACKEND_KEYS)


def parse_size(text, where):
    """Bytes from ``"2GiB"``, ``"500MB"``, ``1048576`` or a share of the filesystem ``"5%"``.

    Returns an int (bytes) or a float in (0, 1) for a percentage.
    """
    if isinstance(text, int) and not isinstance(text, bool) and text >= 0:
        return text
    if isinstance(text, str) and text.strip().endswith("%"):
        try:
            pct = float(text.strip()[:-1])
        except ValueError:
            pct = -1.0
        if 0 < pct < 100:
            return pct / 100.0
    elif isinstance(text, str):
        m = _SIZE.match(text)
        if m:
            return int(float(m.group(1)) * _UNITS[(m.group(2) or "B").lower()])
    raise ConfigError(f"{where} must be a size such as \"2GiB\", \"500MB\", 1048576 or \"5%\", "
                      f"got {text!r}")


def _kind(where, value, kind, name):
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        raise ConfigError(f"{where} must be {name}, got {value!r}")


@dataclass(frozen=True)
class ServiceSection:
    """``[service]``: where data goes and how the processing queue behaves."""

    data_dir: str = "/var/lib/hrstereo"
    queue_size: int = 4
    queue_policy: str = "newest-first"
    raw_queue: int = 8
    process_nice: int = 10
    raw_format: str = "png"
    png_compression: int = 1
    stop_timeout: float = 20.0
    status_interval: float = 10.0
    process: bool = True

    def __post_init__(self):
        t = "[service]"
        _kind(f"{t} data_dir", self.data_dir, str, "a folder path")
        if not self.data_dir:
            raise ConfigError(f"{t} data_dir must not be empty")
        check_number(f"{t} queue_size", self.queue_size, 1, 10_000, integer=True)
        check_choice(f"{t} queue_policy", self.queue_policy, QUEUE_POLICIES)
        check_number(f"{t} raw_queue", self.raw_queue, 1, 1000, integer=True)
        check_number(f"{t} process_nice", self.process_nice, 0, 19, integer=True)
        check_choice(f"{t} raw_format", self.raw_format, RAW_FORMATS)
        check_number(f"{t} png_compression", self.png_compression, 0, 9, integer=True)
        check_number(f"{t} stop_timeout", self.stop_timeout, 0, 3600, lo_open=True)
        check_number(f"{t} status_interval", self.status_interval, 0, 3600, lo_open=True)
        _kind(f"{t} process", self.process, bool, "true or false")


@dataclass(frozen=True)
class DiskSection:
    """``[disk]``: below ``derived_min_free`` derived products stop; below ``capture_min_free``
    raw capture stops too. Sizes in bytes, or a float share of the filesystem."""

    derived_min_free: int | float = 2 * 2**30
    capture_min_free: int | float = 512 * 2**20
    check_interval: float = 1.0

    def __post_init__(self):
        check_number("[disk] check_interval", self.check_interval, 0, 600, lo_open=True)


@dataclass(frozen=True)
class TriggerSection:
    """``[trigger]``: the trigger board on a serial port (path or pyserial URL)."""

    port: str = "/dev/ttyACM0"
    baudrate: int = 115200
    rate_hz: float = 5.0
    control: bool = True
    software_trigger: bool = False
    match_tolerance: float = 0.05
    match_latency: float = 0.0
    read_timeout: float = 0.2

    def __post_init__(self):
        t = "[trigger]"
        _kind(f"{t} port", self.port, str, "a device path or pyserial URL")
        check_number(f"{t} baudrate", self.baudrate, 300, 12_000_000, integer=True)
        check_number(f"{t} rate_hz", self.rate_hz, 0, 1000, lo_open=True)
        _kind(f"{t} control", self.control, bool, "true or false")
        _kind(f"{t} software_trigger", self.software_trigger, bool, "true or false")
        check_number(f"{t} match_tolerance", self.match_tolerance, 0, 10, lo_open=True)
        check_number(f"{t} match_latency", self.match_latency, 0, 10)
        check_number(f"{t} read_timeout", self.read_timeout, 0, 10, lo_open=True)


def _camera_identity(side, spec):
    """Which device a side's table names, or None where the backend has no such notion."""
    backend = spec["backend"]
    if backend in ("pylon", "harvesters"):
        producer = spec.get("cti")  # harvesters: index 0 of two producers are two cameras
        if "serial" in spec:
            return (backend, "serial", str(spec["serial"]), producer)
        if "index" in spec:
            return (backend, "index", spec["index"], producer)
        raise ConfigError(f"[camera.{side}] needs serial (or index): without either, both sides "
                          "would open the first camera found")
    if backend == "opencv":
        return (backend, "device", spec.get("device", 0))
    return None


@dataclass(frozen=True)
class CameraSection:
    """``[camera]`` (trigger settings and pairing) with ``[camera.left]``/``[camera.right]``."""

    left: dict = field(default_factory=dict)
    right: dict = field(default_factory=dict)
    mode: str = "On"
    source: str = "Line1"
    activation: str = "RisingEdge"
    exposure_us: float | None = None
    gain_db: float | None = None
    pairing: str = "frame_id"
    pair_tolerance: float = 0.05
    pair_window: int = 8
    grab_timeout: float = 1.0

    def __post_init__(self):
        t = "[camera]"
        ident = {}
        for side in ("left", "right"):
            spec = getattr(self, side)
            if not isinstance(spec, dict) or not spec:
                raise ConfigError(f"[camera.{side}] is missing: give at least its backend")
            check_choice(f"[camera.{side}] backend", spec.get("backend"), BACKENDS)
            ident[side] = _camera_identity(side, spec)
        if ident["left"] is not None and ident["left"] == ident["right"]:
            raise ConfigError(f"[camera.left] and [camera.right] name the same camera "
                              f"({ident['left'][1]} = {ident['left'][2]!r}); give each side its "
                              "own")
        check_choice(f"{t} mode", self.mode, TRIGGER_MODES)
        check_choice(f"{t} source", self.source, ("Line1", "Line2", "Line3", "Line4", "Software"))
        check_choice(f"{t} activation", self.activation, TRIGGER_ACTIVATIONS)
        if self.exposure_us is not None:
            check_number(f"{t} exposure_us", self.exposure_us, 0, 10_000_000, lo_open=True)
        if self.gain_db is not None:
            check_number(f"{t} gain_db", self.gain_db, 0, 100)
        check_choice(f"{t} pairing", self.pairing, PAIRING_KEYS)
        check_number(f"{t} pair_tolerance", self.pair_tolerance, 0, 10, lo_open=True)
        check_number(f"{t} pair_window", self.pair_window, 1, 1000, integer=True)
        check_number(f"{t} grab_timeout", self.grab_timeout, 0, 600, lo_open=True)


@dataclass(frozen=True)
class PipelineSection:
    """``[pipeline]``: the guide, the model, the calibration, outputs and any stage parameter
    (``[pipeline.params]``, names as ``hrstereo run --param``). ``outputs``: the product files
    to write (keys of ``hrstereo.pipeline.outputs.FILES``); ``float_format``: "pfm" or "tiff"."""

    guide: str | None = None
    model: str | None = None
    calibration: str | None = None
    ply: bool = False
    #: the onboard default, by bench/outputs.py at 4K: 26 MB a pair (0.8x the raw pair) in about
    #: 1.5 s, against 447 MB in 6 s for every file as PFM (the ground's default)
    outputs: list | None = ("disparity", "dense", "confidence", "depth_png")
    float_format: str = "tiff"
    params: dict = field(default_factory=dict)

    def __post_init__(self):
        t = "[pipeline]"
        from ..pipeline.outputs import OutputSpec
        try:
            OutputSpec(self.outputs, self.float_format)
        except ConfigError as e:
            raise ConfigError(f"{t} outputs / float_format: {e}") from None
        if self.guide is not None:
            from ..guidance import GUIDES
            check_choice(f"{t} guide", self.guide, GUIDES)
        for key in ("model", "calibration"):
            value = getattr(self, key)
            if value is not None:
                _kind(f"{t} {key}", value, str, "a file path")
                if not Path(value).is_file():
                    raise ConfigError(f"{t} {key}: no such file {value}")
        _kind(f"{t} ply", self.ply, bool, "true or false")
        _kind("[pipeline.params]", self.params, dict, "a table")


@dataclass(frozen=True)
class Config:
    """The whole configuration; ``path`` is the file it came from."""

    service: ServiceSection = ServiceSection()
    disk: DiskSection = DiskSection()
    trigger: TriggerSection = TriggerSection()
    camera: CameraSection = None
    pipeline: PipelineSection = PipelineSection()
    path: str | None = None

    @property
    def data_dir(self):
        return Path(self.service.data_dir)


_SECTIONS = {"service": ServiceSection, "disk": DiskSection, "trigger": TriggerSection,
             "camera": CameraSection, "pipeline": PipelineSection}


def _section(name, cls, table):
    if not isinstance(table, dict):
        raise ConfigError(f"[{name}] must be a table")
    names = [f.name for f in dataclasses.fields(cls)]
    for key in table:
        if key not in names:
            raise ConfigError(f"Invalid field {key!r} in [{name}]; valid fields are "
                              f"{', '.join(names)}")
    values = dict(table)
    if cls is DiskSection:
        for key in ("derived_min_free", "capture_min_free"):
            if key in values:
                values[key] = parse_size(values[key], f"[disk] {key}")
    return cls(**values)


def _check_watermarks(disk):
    a, b = disk.derived_min_free, disk.capture_min_free
    if isinstance(a, float) != isinstance(b, float):
        return  # one absolute, one relative: compared against the filesystem at run time
    if a <= b:
        raise ConfigError("[disk] derived_min_free must be above capture_min_free, so derived "
                          f"products stop before raw capture does (got {a} <= {b})")
    if isinstance(b, int) and b <= 0:
        raise ConfigError("[disk] capture_min_free must be above 0: the disk is never filled")


def config_from_dict(data, path=None):
    """Build a :class:`Config` from parsed TOML; raises ConfigError naming the bad key."""
    for name in data:
        if name not in _SECTIONS:
            raise ConfigError(f"Invalid table [{name}]; valid tables are {', '.join(_SECTIONS)}")
    if "camera" not in data:
        raise ConfigError("[camera] is missing: the service needs [camera.left] and [camera.right]")
    parts = {name: _section(name, cls, data.get(name, {})) for name, cls in _SECTIONS.items()}
    _check_watermarks(parts["disk"])
    return Config(path=None if path is None else str(path), **parts)


def load_config(path):
    """Read and check a TOML configuration file.

    Raises
    ------
    ConfigError
        If the file is missing, is not TOML, or a key is unknown or out of range; the message
        names the file and the key.
    """
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except OSError as e:
        raise ConfigError(f"cannot read configuration {path}: {e.strerror}") from e
    except UnicodeDecodeError as e:
        raise not_text(path, e) from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path} is not valid TOML: {e}") from e
    try:
        return config_from_dict(data, path)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from e
