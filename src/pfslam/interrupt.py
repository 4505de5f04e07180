"""Ctrl-C between filter steps: a SIGINT handler that records the signal instead of raising.

Long runs write what they have when interrupted (``docs/design.md``, section CLI).  Outputs that agree
with each other need the interrupt to land *between* two steps: a ``KeyboardInterrupt`` raised in the
middle of one (after grid SLAM inserted a scan into its maps but before it committed the poses, say)
leaves a state that no run stopped after a whole number of steps would have.  The loops of the
filters therefore run inside :func:`deferred_interrupt`, which, in the main thread, replaces the
SIGINT handler by one that only records the signal; the loop looks at
:attr:`InterruptRequest.requested` before each step and stops there.  A second Ctrl-C while the
first is pending is handed to the previous handler (by default it raises ``KeyboardInterrupt`` at
once): the escape hatch from a step that takes too long.

Outside the main thread (where Python delivers no signals) and when the handler in place is not a
Python callable (``SIG_IGN``, ``SIG_DFL``, one installed from C) nothing is replaced; the request is
then never set and interrupts, if any, arrive as exceptions as before.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

__all__ = ["InterruptRequest", "deferred_interrupt"]


class InterruptRequest:
    """What :func:`deferred_interrupt` yields: whether a SIGINT arrived while it was active.

    Attributes
    ----------
    requested : bool
        A SIGINT was received (and deferred).
    active : bool
        The SIGINT handler was replaced (main thread, Python-level previous handler).
    """

    __slots__ = ("requested", "active", "_previous")

    def __init__(self) -> None:
        self.requested = False
        self.active = False
        self._previous = None

    def check(self) -> None:
        """Raise ``KeyboardInterrupt`` if a SIGINT was deferred (the request stays set)."""
        if self.requested:
            raise KeyboardInterrupt

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if not self.requested:
            self.requested = True
            return
        # a second Ctrl-C: the escape hatch, past any enclosing deferrals (marked as requested too)
        prev = self._previous
        while isinstance(getattr(prev, "__self__", None), InterruptRequest):
            prev.__self__.requested = True
            prev = prev.__self__._previous
        if callable(prev):
            prev(signum, frame)


@contextmanager
def deferred_interrupt() -> Iterator[InterruptRequest]:
    """Defer SIGINT to the caller's check points for the duration of the ``with`` block.

    Yields
    ------
    InterruptRequest
        ``requested`` turns True when a SIGINT arrives; a second one while it is True goes to the
        previous handler (``KeyboardInterrupt`` by default).  On exit the previous handler is put
        back; a deferred signal is not raised again (the caller reports it, e.g. as
        ``interrupted``).  Nested blocks pass a request they received on to the enclosing one.

    Examples
    --------
    >>> with deferred_interrupt() as stop:
    ...     for k in range(3):
    ...         if stop.requested:
    ...             break
    """
    req = InterruptRequest()
    if threading.current_thread() is not threading.main_thread():
        yield req
        return
    previous = signal.getsignal(signal.SIGINT)
    if not callable(previous):
        yield req
        return
    req._previous = previous
    signal.signal(signal.SIGINT, req._handle)
    req.active = True
    try:
        yield req
    finally:
        signal.signal(signal.SIGINT, previous)
        req.active = False
        outer = getattr(previous, "__self__", None)
        if req.requested and isinstance(outer, InterruptRequest):
            outer.requested = True
