"""``hrstereo serve``'s arguments and entry point (cli.py only delegates here)."""
from __future__ import annotations

import logging

from .config import load_config

__all__ = ["add_parser", "cmd_serve"]

_log = logging.getLogger(__name__)


def add_parser(sub):
    """Add the ``serve`` subcommand to ``cli.py``'s subparsers."""
    p = sub.add_parser("serve", help="the onboard service: triggered capture, raw pairs first, "
                                     "depth maps from a queue (systemd Type=notify)")
    p.add_argument("--config", required=True,
                   help="TOML configuration (see systemd/config.example.toml)")
    p.add_argument("--check", action="store_true",
                   help="check the configuration and exit (0 if it is valid): every key, the "
                        "data folder, the calibration, the model, the pipeline parameters, "
                        "and (a warning) whether the raw store keeps up with rate_hz")
    p.add_argument("--probe", action="store_true",
                   help="with --check: also open the cameras and the trigger board's port")
    p.set_defaults(func=cmd_serve)
    return p


def cmd_serve(args):
    from .service import Service, make_cameras
    from .preflight import preflight, probe_hardware
    config = load_config(args.config)
    if args.probe and not args.check:
        raise ValueError("--probe goes with --check")
    if args.check:
        make_cameras(config)  # the camera tables' keys, checked by their backends
        preflight(config, rate=True)
        if args.probe:
            probe_hardware(config)
        _log.info("%s: configuration valid; data in %s", args.config, config.data_dir)
        return 0
    service = Service(config)
    try:
        return service.run()
    except Exception:
        service.notifier.status("failed to start; see the journal")
        raise
    finally:
        service.notifier.close()
