"""TimeLapseNavigator: where in the day the viewer is, as a pure state machine.

The lapse table holds two sky entries per shadow step (the seed system's layout): moving
from entry 2k to 2k+1 changes only the sky image, from 2k+1 to 2k+2 the sky and the shadows.
The navigator plays the whole day in ``period_s`` seconds of wall time (default 30),
pauses and resumes, steps one entry forward or back, jumps to a time of day, and sets the
exposure automatically (the entry's ``exposure_stops``, from its luminance) or manually.
Time comes from an injected clock (``clock()`` -> seconds), so tests drive it with a fake.

Configured from TOML::

    [navigator]
    period_s = 30          # seconds for the whole day
    start = "06:30"        # local time of the first frame (default: the first entry)
    loop = true            # wrap at the end of the day (else stop there)
    exposure = "auto"      # or a number of stops (manual)
    exposure_offset_stops = 0.0
"""

import time
import tomllib
from dataclasses import dataclass

import numpy as np

from meshprep.core.clock import minutes_of, parse_hhmm
from meshprep.infra.errors import InputError
from meshprep.runtime.evaluate import step_constants


@dataclass
class NavigatorConfig:
    period_s: float = 30.0
    start: str | None = None
    loop: bool = True
    exposure: str | float = "auto"
    exposure_offset_stops: float = 0.0

    KEYS = ("period_s", "start", "loop", "exposure", "exposure_offset_stops")

    @classmethod
    def from_toml(cls, path):
        try:
            with open(path, "rb") as fh:
                doc = tomllib.load(fh)
        except FileNotFoundError:
            raise InputError(f"{path}: no such navigator configuration file") from None
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"{path}: not valid TOML ({exc})") from None
        table = doc.get("navigator", doc)
        unknown = sorted(set(table) - set(cls.KEYS))
        if unknown:
            raise InputError(f"{path}: [navigator] unknown key(s) {', '.join(unknown)} "
                             f"(known: {', '.join(cls.KEYS)})")
        cfg = cls(**{k: table[k] for k in cls.KEYS if k in table})
        cfg.check(str(path))
        return cfg

    def check(self, where="navigator"):
        if not isinstance(self.period_s, (int, float)) or not self.period_s > 0:
            raise InputError(f"{where}: [navigator.period_s] must be a number of seconds > 0, got {self.period_s!r}")
        if not (self.exposure == "auto" or isinstance(self.exposure, (int, float))):
            raise InputError(f"{where}: [navigator.exposure] must be \"auto\" or a number of stops, "
                             f"got {self.exposure!r}")
        if not isinstance(self.loop, bool):
            raise InputError(f"{where}: [navigator.loop] must be true or false, got {self.loop!r}")


class TimeLapseNavigator:
    """The current position in a lapse table.

    Parameters
    ----------
    lapse : dict — lapse.json (``entries`` with ``time_local``, ``shadow_step``, ...)
    config : NavigatorConfig
    clock : callable returning seconds (monotonic); ``time.monotonic`` by default

    The position is a float entry index in [0, n); the current entry is its floor.
    """

    def __init__(self, lapse, config=None, clock=None, continuous=False):
        self.lapse = lapse
        self.continuous = bool(continuous)  # a package with continuous shadows: draw between entries
        self.entries = lapse["entries"]
        if not self.entries:
            raise InputError("lapse table has no entries")
        self.config = config or NavigatorConfig()
        self.config.check()
        self.clock = clock or time.monotonic
        self.n = len(self.entries)
        self._minutes = [minutes_of(e["time_local"]) for e in self.entries]
        self._position = float(self.index_of(self.config.start)) if self.config.start else 0.0
        self._playing = False
        self._t0 = None
        self.manual_stops = None if self.config.exposure == "auto" else float(self.config.exposure)
        self.offset_stops = float(self.config.exposure_offset_stops)

    # -- time flow -----------------------------------------------------------------------------
    @property
    def entries_per_second(self):
        return self.n / float(self.config.period_s)

    def _sync(self):
        """Advance the position by the wall time since the last call (while playing)."""
        if not self._playing:
            return
        now = self.clock()
        self._position += (now - self._t0) * self.entries_per_second
        self._t0 = now
        if self._position >= self.n:
            if self.config.loop:
                self._position %= self.n
            else:
                self._position = float(self.n - 1)
                self._playing = False

    def play(self):
        self._sync()
        if not self._playing:
            self._playing = True
            self._t0 = self.clock()

    def pause(self):
        self._sync()
        self._playing = False

    def toggle(self):
        self.pause() if self.playing else self.play()

    @property
    def playing(self):
        self._sync()
        return self._playing

    @property
    def position(self):
        self._sync()
        return self._position

    @property
    def index(self):
        return min(int(self.position), self.n - 1)

    # -- discrete moves --------------------------------------------------------------------------
    def step(self, k=1):
        """Move ``k`` entries (negative: back), wrapping around the day when looping."""
        self._sync()
        i = int(self._position) + int(k)
        if self.config.loop:
            i %= self.n
        else:
            i = max(0, min(self.n - 1, i))
        self._position = float(i)
        if self._playing:
            self._t0 = self.clock()

    def index_of(self, hhmm):
        """The entry nearest to local time "HH:MM"."""
        target = parse_hhmm(hhmm)
        return min(range(self.n), key=lambda i: abs(self._minutes[i] - target))

    def position_of(self, hhmm):
        """The float entry position of local time "HH:MM", between the entries around it
        (clamped to the table)."""
        target = parse_hhmm(hhmm)
        return float(np.interp(target, self._minutes, np.arange(self.n, dtype=np.float64)))

    def jump(self, hhmm):
        """To the entry nearest to "HH:MM"; with ``continuous``, to the time itself."""
        self._sync()
        self._position = self.position_of(hhmm) if self.continuous else float(self.index_of(hhmm))
        if self._playing:
            self._t0 = self.clock()

    # -- exposure ---------------------------------------------------------------------------------
    def set_exposure(self, stops=None, offset=None):
        """Manual exposure (``stops``), back to automatic (``stops=None``), and/or an offset
        in stops added to the automatic exposure."""
        self.manual_stops = None if stops is None else float(stops)
        if offset is not None:
            self.offset_stops = float(offset)

    def nudge_exposure(self, delta_stops):
        if self.manual_stops is None:
            self.offset_stops += float(delta_stops)
        else:
            self.manual_stops += float(delta_stops)

    @property
    def stops(self):
        e = self.entries[self.index]
        return self.manual_stops if self.manual_stops is not None else e["exposure_stops"] + self.offset_stops

    # -- what to draw -------------------------------------------------------------------------------
    @property
    def entry(self):
        return self.entries[self.index]

    def constants(self):
        """The shader constants of the current entry at the current exposure; with
        ``continuous``, of the current position between entries (sun, sky and exposure
        blended, the shadows between steps)."""
        if self.continuous:
            from meshprep.runtime.evaluate import constants_at

            return constants_at(self.lapse, min(self.position, self.n - 1.0), stops=self.manual_stops,
                                offset_stops=self.offset_stops)
        return step_constants(self.entry, stops=self.stops, index=self.index)

    def transition(self, i, j):
        """What changes from entry i to entry j: "none", "sky" or "sky+shadows"."""
        a, b = self.entries[i], self.entries[j]
        if i == j:
            return "none"
        return "sky" if a["shadow_step"] == b["shadow_step"] else "sky+shadows"
