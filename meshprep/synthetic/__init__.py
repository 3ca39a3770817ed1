"""Deterministic synthetic stand-ins for the seed system's data: a Parthenon-like scanned
temple in chunks, a rocky plateau, CAD filler with defects, a viewing room, and a day of
HDR sky probes. Same scale and seed give byte-identical files."""
