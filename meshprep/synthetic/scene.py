"""The whole synthetic scene in memory: temple, ground, filler, room, sky day."""

import datetime as dt
from zoneinfo import ZoneInfo

import numpy as np

from meshprep.sky.ephemeris import sunrise_sunset
from meshprep.synthetic import filler as filler_mod
from meshprep.synthetic import temple as temple_mod
from meshprep.synthetic import terrain
from meshprep.synthetic.scales import SCALES

SITE = {"name": "Athens, Acropolis (synthetic)", "latitude_deg": 37.9715, "longitude_deg": 23.7267,
        "elevation_m": 150.0, "timezone": "Europe/Athens"}
DEFAULT_DATE = dt.date(2026, 6, 21)

# The room: 4 x 4 x 2.5 m north-west of the temple on the plateau; two display walls meet
# at its south-east corner, 2.0 x 1.5 m each (4:3), at eye height, looking at the temple.
ROOM_MIN = np.array([-57.0, 50.0, 0.0])
ROOM_MAX = np.array([-53.0, 54.0, 2.5])
WINDOWS = [
    {"name": "east", "origin": [-53.0, 52.1, 0.5], "u": [0.0, -2.0, 0.0], "v": [0.0, 0.0, 1.5],
     "pixels": [1024, 768]},
    {"name": "south", "origin": [-53.1, 50.0, 0.5], "u": [-2.0, 0.0, 0.0], "v": [0.0, 0.0, 1.5],
     "pixels": [1024, 768]},
]


def probe_times(date, minutes, tz):
    """Local times every ``minutes`` from 30 min before sunrise to 30 min after sunset."""
    rise, set_ = sunrise_sunset(date, tz, SITE["latitude_deg"], SITE["longitude_deg"], SITE["elevation_m"])
    start = dt.datetime.combine(date, dt.time(0, 0), tzinfo=ZoneInfo(tz))
    first = (rise - start).total_seconds() / 60 - 30
    last = (set_ - start).total_seconds() / 60 + 30
    k0, k1 = int(np.floor(first / minutes)), int(np.ceil(last / minutes))
    return [start + dt.timedelta(minutes=k * minutes) for k in range(k0, k1 + 1)]


def make_geometry(scale="small", seed=0, progress=None):
    """Temple (one mesh with albedo and part labels), ground, filler, and facts for tests."""
    s = SCALES[scale]
    rng = np.random.default_rng(seed)
    temple, info = temple_mod.make_temple(s.temple_triangles, rng, n_holes=s.holes)
    if progress:
        progress(1)
    x0, y0, x1, y1 = temple_mod.DIM.footprint
    flats = [(x0 - 2.0, y0 - 2.0, x1 + 2.0, y1 + 2.0, -0.03),
             (ROOM_MIN[0] - 2, ROOM_MIN[1] - 2, ROOM_MAX[0] + 2, ROOM_MAX[1] + 2, ROOM_MIN[2])]
    ground = terrain.make_ground(s.ground_half_cells, rng, flats)
    if progress:
        progress(1)
    filler, labels = filler_mod.make_filler(info["holes"])
    info["filler_labels"] = labels
    return temple, ground, filler, info
