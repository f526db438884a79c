"""Parameters the runner changed on the vehicle, put back when the flight ends, whatever ends it."""

from __future__ import annotations

from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.link.link import Link
from offboard.runner.journal import Journal

PARAM_RESTORE_TIMEOUT_S = 2.0


class ChangedParams:
    def __init__(self, link: Link, journal: Journal):
        self.link = link
        self.journal = journal
        self.before: dict[str, tuple[float, int]] = {}  # name -> (old value, MAV_PARAM_TYPE)
        self._restorers: list[Callable[[], None]] = []  # more to put back (the fence's items), newest first

    def remember(self, name: str, old_value: float, param_type: int = mav.MAV_PARAM_TYPE_INT32) -> None:
        self.before.setdefault(name, (old_value, param_type))

    def on_restore(self, action: Callable[[], None]) -> None:
        """Run `action` (once) when the parameters are restored, before them."""
        self._restorers.append(action)

    def restore(self) -> None:
        """Run the restore actions, then set each changed parameter back (once), confirmed by its echo."""
        while self._restorers:
            self._restorers.pop()()
        while self.before:
            name, (value, param_type) = self.before.popitem()
            self._set(name, value, param_type)

    def _set(self, name: str, value: float, param_type: int) -> None:
        req = self.link.params.set(name, value, param_type)
        self.link.wait_for(lambda: req.done, PARAM_RESTORE_TIMEOUT_S)
        ok = self.link.params.settle(req).ok
        self.journal.log("param", f"{name} restored to {value:g}" if ok else f"{name} could not be restored")
