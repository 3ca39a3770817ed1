"""Local times of day: the lapse table's ISO time stamps and the command line's HH:MM, as
minutes after local midnight."""

from meshprep.infra.errors import InputError


def minutes_of(iso):
    """Minutes after local midnight of an ISO time stamp ("2026-06-21T07:30:40+03:00")."""
    t = iso.split("T")[1]
    return int(t[0:2]) * 60 + int(t[3:5]) + int(t[6:8]) / 60


def parse_hhmm(text, what="time"):
    """Local time "HH:MM" -> minutes after midnight, or a clear error naming ``what``."""
    try:
        h, m = (int(x) for x in str(text).split(":"))
        if not (0 <= h < 24 and 0 <= m < 60):
            raise ValueError
    except ValueError:
        raise InputError(f"{what} {text!r}: give local time as HH:MM (00:00 to 23:59)") from None
    return 60 * h + m
