"""Replay time: a clock that plays, pauses, seeks, loops and changes speed against a wall
clock (injected, so tests drive it)."""

from __future__ import annotations

import time
from collections.abc import Callable

__all__ = ["SPEEDS", "PlaybackClock"]

SPEEDS = ("0.25x", "0.5x", "1x", "2x", "4x", "8x")
"""Replay speed choices."""


class PlaybackClock:
    """Replay time: play, pause, speed, seek and loop, against a wall clock.

    Args:
        t_start: first time [s].
        t_end: last time [s].
        speed: replay speed (sim seconds per wall second).
        playing: start playing.
        loop: wrap to ``t_start`` at the end (else pause there).
        wall: wall clock [s] (for tests).
    """

    def __init__(self, t_start: float, t_end: float, *, speed: float = 1.0,
                 playing: bool = True, loop: bool = True,
                 wall: Callable[[], float] = time.monotonic) -> None:
        if t_end < t_start:
            raise ValueError(f"t_end {t_end} < t_start {t_start}")
        if speed <= 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self.t_start, self.t_end = float(t_start), float(t_end)
        self.loop = loop
        self._wall = wall
        self._speed = float(speed)
        self._playing = playing
        self._t0 = self.t_start
        self._w0 = wall()

    @property
    def speed(self) -> float:
        return self._speed

    @property
    def playing(self) -> bool:
        self._settle()
        return self._playing

    @property
    def t(self) -> float:
        """Current replay time [s]."""
        return self._settle()

    def _settle(self) -> float:
        if not self._playing:
            return self._t0
        t = self._t0 + (self._wall() - self._w0) * self._speed
        span = self.t_end - self.t_start
        if t > self.t_end:
            if self.loop and span > 0:
                t = self.t_start + (t - self.t_start) % span
                self._t0, self._w0 = t, self._wall()
            else:
                self._t0, self._playing = self.t_end, False
                t = self.t_end
        return t

    def play(self) -> None:
        t = self._settle()
        if t >= self.t_end and not self.loop:
            t = self.t_start
        self._t0, self._w0, self._playing = t, self._wall(), True

    def pause(self) -> None:
        self._t0, self._playing = self._settle(), False

    def seek(self, t: float) -> None:
        self._settle()
        self._t0 = min(max(float(t), self.t_start), self.t_end)
        self._w0 = self._wall()

    def set_speed(self, speed: float) -> None:
        if speed <= 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self._t0, self._w0 = self._settle(), self._wall()
        self._speed = float(speed)
