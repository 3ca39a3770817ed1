"""The split stage: a CAD filler mesh repaired against the scan (:mod:`meshprep.split.repair`)."""

import time

from meshprep.infra.errors import InputError
from meshprep.pipelines.artefacts import Picture
from meshprep.split.repair import ChunkedScan, repair_filler


def split_stage(inputs, params, progress):
    """inputs: ``filler`` (Mesh or None: the scene has none), ``scan`` (list of Mesh or None);
    outputs: ``filler`` (the repaired Mesh), ``picture``."""
    t0 = time.perf_counter()
    filler = inputs["filler"]
    if filler is None:
        return {"filler": None, "picture": None}, {"stage": "split", "input_triangles": 0, "output_triangles": 0,
                                                   "seconds": 0.0, "note": "the scene has no filler"}
    if filler.textured:  # the seed's CAD filler was untextured; its vertex colour stays
        import logging

        logging.getLogger("meshprep.split.repair").warning(
            "%s: the filler's texture atlases are dropped (the filler is repaired untextured; its vertex colour, "
            "the mean of its texels, is kept)", filler.name)
    # the scan's chunks are read a group at a time, never joined (memory follows a group)
    scan = ChunkedScan(inputs["scan"], threads=params["threads"]) if inputs.get("scan") else None
    max_edge = params["max_edge"]
    if max_edge is None:
        if scan is None:
            raise InputError("give --max-edge M or --scan MESH (the default max edge is the scan's resolution)")
        max_edge = scan.resolution()
    extent = float(max(filler.bounds()[1] - filler.bounds()[0]))
    if extent / max_edge > 2e4:
        raise InputError(f"--max-edge {max_edge} m is too small for a filler {extent:.1f} m across "
                         f"(over 10^8 triangles); check the units")
    with progress.task("repairing the filler", total=1) as advance:
        r = repair_filler(filler, max_edge, scan, tolerance=params["tolerance"], threads=params["threads"])
        advance()
    report = r.report
    report["input"] = filler.name
    report["seconds"] = round(time.perf_counter() - t0, 3)
    from meshprep.pipelines.pictures import split_picture

    return {"filler": r.mesh, "picture": Picture(split_picture, (r.subdivided, r.labels, report))}, report


def split_summary(r):
    if "note" in r:
        return r["note"]
    return (f"{r['input_triangles']:,} -> {r['output_triangles']:,} triangles (max edge {r['max_edge_m']:.3g} m); "
            f"removed {r['duplicate_faces_removed']} duplicate, {r.get('on_scan_removed', 0)} on-scan, "
            f"{r.get('inside_scan_removed', 0)} buried, {r['intersection_faces_removed']} intersecting faces "
            f"({r['intersection_area_m2']:.3g} m²); {r['intersecting_pairs_after']} intersecting pairs left")
