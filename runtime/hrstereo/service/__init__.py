"""The onboard service (``hrstereo serve``): triggered capture, raw pairs saved first, depth maps
from a bounded queue, a backlog for ``hrstereo batch``, disk watermarks, sd_notify.

config.py (TOML), notify.py (sd_notify), disk.py (watermarks), raw_store.py, backlog.py,
work_queue.py (queue and counters), capture.py, process.py, service.py (wiring), command.py (CLI).
"""

from .config import Config, load_config
from .notify import Notifier, watchdog_interval

__all__ = ["Config", "Notifier", "load_config", "watchdog_interval"]
