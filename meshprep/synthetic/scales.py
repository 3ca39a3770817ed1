"""The synthetic scene's scales: what each one generates."""

from dataclasses import dataclass


@dataclass(frozen=True)
class Scale:
    name: str
    temple_triangles: int  # scanned temple, before holes
    ground_half_cells: int  # graded ground grid: cells from the centre to an edge
    chunk_m: float  # voxel size of the chunk grid [m]
    sky_size: tuple  # equirect probe (width, height)
    sky_minutes: int  # minutes between probes
    holes: int


SCALES = {
    "small": Scale("small", 150_000, 80, 16.0, (128, 64), 20, 6),
    "medium": Scale("medium", 2_000_000, 250, 8.0, (256, 128), 10, 10),
    "large": Scale("large", 10_000_000, 500, 6.0, (512, 256), 5, 14),
}
