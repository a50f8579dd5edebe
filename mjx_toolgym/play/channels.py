"""What passes between the play loop and the viewer's threads: key presses in (`KeyQueue`,
the viewer's key callback, called on its render thread) and overlay texts out
(`OverlayPoster`, so the loop never waits for a frame to be drawn)."""

from __future__ import annotations

import queue
import threading
from typing import Any


class KeyQueue:
    """The viewer's key callback: key presses queued for the loop, from any thread."""

    def __init__(self):
        self._queue: queue.SimpleQueue[int] = queue.SimpleQueue()

    def __call__(self, key: int) -> None:
        """Queues a key press (a GLFW key code)."""
        self._queue.put(int(key))

    def drain(self) -> list[int]:
        """The keys pressed since the last call, oldest first."""
        taken = []
        while True:
            try:
                taken.append(self._queue.get_nowait())
            except queue.Empty:
                return taken


class OverlayPoster:
    """Hands the overlay texts to the viewer from a thread of its own.

    `set_texts` waits until the viewer has drawn the text before, a frame at worst; here that
    wait holds up this thread only, and a text that is overtaken before it is sent is dropped.
    """

    def __init__(self, viewer: Any):
        self._viewer = viewer
        self._latest: list | None = None
        self._open = True
        self._wake = threading.Condition()
        self._thread = threading.Thread(target=self._post, daemon=True)
        self._thread.start()

    def put(self, texts: list) -> None:
        """Queues `texts` for the viewer, replacing any not sent yet; returns at once."""
        with self._wake:
            self._latest = texts
            self._wake.notify()

    def close(self, timeout: float = 1.0) -> None:
        """Stops the thread (the texts not sent yet are dropped)."""
        with self._wake:
            self._open = False
            self._wake.notify()
        self._thread.join(timeout)

    def _post(self) -> None:
        while True:
            with self._wake:
                self._wake.wait_for(lambda: self._latest is not None or not self._open)
                if not self._open:
                    return
                texts, self._latest = self._latest, None
            if self._viewer.is_running():
                self._viewer.set_texts(texts)
