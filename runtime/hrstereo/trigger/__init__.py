"""The trigger board: a microcontroller that pulses both cameras and reports every pulse.

:class:`TriggerBoard` is the host side (pyserial), :class:`BoardSimulator` a board on a pty for
tests and the bench, ``PROTOCOL.md`` the line protocol between them.
"""
from .board import TriggerBoard
from .clock import ClockModel
from .events import TriggerEvent
from .simulator import BoardSimulator

__all__ = ["TriggerBoard", "TriggerEvent", "ClockModel", "BoardSimulator"]
