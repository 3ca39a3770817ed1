"""Stage 5, ``sky``: the sun's position (:mod:`.ephemeris`), real spherical harmonics
(:mod:`.sh`), the sun found in probes and its path fitted (:mod:`.sun`), each probe's SH with the
sun masked out (:mod:`.encode`), and a physical clear sky where probes are missing
(:mod:`.skymodel`)."""
