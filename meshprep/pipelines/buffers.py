"""The buffers stage: a mesh cut into ≤ 20k-triangle, vertex-cache-optimised buffers
(:mod:`meshprep.buffers.cut`), written as numbered OBJ files and one glTF."""

import time

from meshprep.buffers.cut import make_buffers


class Buffers(list):
    """The buffers (a list of :class:`~meshprep.buffers.cut.Buffer`) and how buffers.glb is
    written (``compress``: EXT_meshopt_compression)."""

    compress = False


def buffers_stage(inputs, params, progress):
    """inputs: ``mesh``; outputs: ``buffers`` (:class:`Buffers`)."""
    t0 = time.perf_counter()
    with progress.task("cutting buffers", total=1) as advance:
        buffers, report = make_buffers(inputs["mesh"], params["max_triangles"], params["max_vertices"])
        advance()
    out = Buffers(buffers)
    out.compress = bool(params.get("compress", False))
    report["compressed"] = out.compress
    report["seconds"] = round(time.perf_counter() - t0, 3)
    return {"buffers": out}, report


def buffers_summary(r):
    return (f"{r['buffers']} buffers (largest {r['largest_buffer_triangles']:,} triangles, "
            f"{r['largest_buffer_vertices']:,} vertices; vertex duplication {100 * r['vertex_duplication']:.2f} %)")
