"""``meshprep synth``: write the synthetic scene and its manifest to a folder."""

import csv
import io
import json
import time
from dataclasses import dataclass

import numpy as np

from meshprep.core.chunks import voxel_chunks
from meshprep.formats.meshio import write_ply
from meshprep.formats.probes import write_hdr
from meshprep.pipelines.artefacts import FolderContent
from meshprep.synthetic import scene as synthetic
from meshprep.synthetic.filler import LABELS as FILLER_LABELS
from meshprep.synthetic.scales import SCALES
from meshprep.synthetic.sky import sky_day
from meshprep.synthetic.temple import PARTS

#: the ground atlas's texel with --textures [m] (900 m square: 3600 texels a side)
GROUND_TEXEL_M = 0.25


def _toml_value(v):
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(round(v, 6))
    return str(v)


def manifest_text(date, times, n_chunk_files, scale, seed):
    site = dict(synthetic.SITE)
    lines = [f"# meshprep scene: synthetic Parthenon-like temple ({scale} scale, seed {seed})",
             "# Frame: metres, x east, y north, z up; times are local civil times at the site.", "",
             "[site]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in site.items() if k != "timezone"]
    lines += [f"date = {date.isoformat()}", f"timezone = {_toml_value(site['timezone'])}", "",
              "[model]", f"# {n_chunk_files} scanned chunks on a voxel grid",
              'chunks = "temple/chunk_*.ply"', 'ground = "ground.ply"', 'filler = "filler.ply"',
              'units = "m"', "",
              "[room]", f"min = {_toml_value([float(x) for x in synthetic.ROOM_MIN])}",
              f"max = {_toml_value([float(x) for x in synthetic.ROOM_MAX])}"]
    for w in synthetic.WINDOWS:
        lines += ["", "[[room.window]]"] + [f"{k} = {_toml_value(v)}" for k, v in w.items()]
    lines += ["", "[sky]", 'probes = "sky/sky_*.hdr"', 'mapping = "equirect"',
              "times = [" + ", ".join(f'"{t.strftime("%H:%M")}"' for t in times) + "]", "",
              "[lapse]", "shadow_steps = 92", "sky_per_step = 2", ""]
    return "\n".join(lines)


def synth_stage(inputs, params, progress):
    """The synthetic scene (no inputs): outputs ``scene``, the folder's content
    (:class:`~meshprep.pipelines.artefacts.FolderContent`: the chunks, ground, filler, the
    day of probes, their truth table and scene.toml), computed here and written by its
    writer."""
    s = SCALES[params["scale"]]
    seed = params["seed"]
    date = params["date"] or synthetic.DEFAULT_DATE
    minutes = params["minutes"] or s.sky_minutes
    t0 = time.perf_counter()
    times = synthetic.probe_times(date, minutes, synthetic.SITE["timezone"])
    texel = None
    if params.get("textures"):
        texel = (params.get("texel_mm") or {"small": 20.0, "medium": 10.0, "large": 5.0}[s.name]) / 1000.0
    files, report = _compute(s, seed, date, times, progress, texel)
    report["seconds"] = round(time.perf_counter() - t0, 3)
    return {"scene": FolderContent(files.write)}, report


def synth_summary(r):
    return (f"{r['temple_triangles']:,} scan triangles in {r['chunks']} chunks, {r['ground_triangles']:,} ground, "
            f"{r['filler_triangles']} filler, {r['sky_images']} sky probes")


@dataclass
class _SceneFiles:
    """The synthetic scene in memory, and how its folder is written."""

    s: object
    seed: int
    date: object
    times: list
    chunks: list
    ground: object
    filler: object
    images: list
    truth: dict
    facts: dict

    def write(self, out):
        for key, chunk, _ in self.chunks:
            write_ply(out / "temple" / "chunk_{:02d}_{:02d}_{:02d}.ply".format(*key), chunk)
        write_ply(out / "ground.ply", self.ground)
        write_ply(out / "filler.ply", self.filler)
        names = [f"sky_{t.strftime('%H%M')}.hdr" for t in self.times]
        for name, image in zip(names, self.images):
            write_hdr(out / "sky" / name, image)
        truth = self.truth
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(["file", "time", "azimuth_deg", "elevation_deg", "true_elevation_deg", "dir_x", "dir_y",
                         "dir_z", "irradiance_r", "irradiance_g", "irradiance_b", "clear_irradiance_r",
                         "clear_irradiance_g", "clear_irradiance_b", "cloud_transmittance", "airmass"])
        for k, (name, t) in enumerate(zip(names, self.times)):
            d = truth["direction"][k]
            row = [name, t.isoformat(), truth["azimuth_deg"][k], truth["elevation_deg"][k],
                   truth["true_elevation_deg"][k], *d, *truth["irradiance"][k], *truth["clear_irradiance"][k],
                   truth["cloud_transmittance"][k], truth["airmass"][k]]
            writer.writerow([row[0], row[1]] + [f"{x:.9g}" for x in row[2:]])
        (out / "sky" / "sun_truth.csv").write_text(buf.getvalue())
        (out / "truth").mkdir(exist_ok=True)
        (out / "truth" / "scene.json").write_text(json.dumps(self.facts, indent=2) + "\n")
        (out / "scene.toml").write_text(manifest_text(self.date, self.times, len(self.chunks), self.s.name, self.seed))


def _compute(s, seed, date, times, progress, texel=None):
    with progress.task("geometry", total=2) as advance:
        temple, ground, filler, info = synthetic.make_geometry(s.name, seed, advance)
    chunks = voxel_chunks(temple, s.chunk_m, origin=temple.bounds()[0] - 1e-3)
    atlases = {}
    if texel is not None:
        from meshprep.synthetic.textures import texture_facades, texture_ground

        with progress.task("texture atlases", total=len(chunks) + 1) as advance:
            done = []
            for k, (key, chunk, src) in enumerate(chunks):
                done.append((key, texture_facades(chunk, texel, seed * 1000 + k, "chunk_{:02d}_{:02d}_{:02d} facade"
                                                  .format(*key)), src))
                advance()
            chunks = done
            ground = texture_ground(ground, GROUND_TEXEL_M, seed)
            advance()
        atlases = {"facade_texel_m": texel, "ground_texel_m": GROUND_TEXEL_M,
                   "chunk_atlases": sum(1 for _, c, _ in chunks if c.textured),
                   "atlas_texels": int(sum(t.size[0] * t.size[1] for _, c, _ in chunks for t in c.textures)
                                       + sum(t.size[0] * t.size[1] for t in ground.textures))}
    site = (synthetic.SITE["latitude_deg"], synthetic.SITE["longitude_deg"], synthetic.SITE["elevation_m"])
    with progress.task("sky probes", total=len(times)) as advance:
        images, truth = sky_day(times, site, *s.sky_size, seed=seed, progress=advance)
    n_temple = temple.n_faces
    facts = {
        "scale": s.name, "seed": seed, "date": date.isoformat(),
        "temple": {"triangles": n_temple, "vertices": temple.n_verts, "edge_m": info["edge_m"],
                   "noise_m": info["noise_m"], "triangles_by_part": info["triangles_by_part"],
                   "holes": info["holes"]},
        "chunks": {"voxel_m": s.chunk_m, "count": len(chunks),
                   "files": ["temple/chunk_{:02d}_{:02d}_{:02d}.ply".format(*k) for k, _, _ in chunks]},
        "ground": {"triangles": ground.n_faces},
        "filler": {"triangles": filler.n_faces, "labels": FILLER_LABELS,
                   "face_label": info["filler_labels"].tolist()},
        "sky": {"images": len(times), "size": list(s.sky_size), "minutes": int(
            round((times[1] - times[0]).total_seconds() / 60)) if len(times) > 1 else 0,
                "model": "Preetham 1999 clear sky, Kasten-Young air mass, drifting clouds",
                "cover_hours": truth["cover_hours"].tolist()},
        "parts": list(PARTS),
    }
    report = {"stage": "synth", "input_triangles": 0,
              "output_triangles": n_temple + ground.n_faces + filler.n_faces,
              "temple_triangles": n_temple, "temple_target": s.temple_triangles,
              "ground_triangles": ground.n_faces, "filler_triangles": filler.n_faces,
              "chunks": len(chunks), "sky_images": len(times),
              "sun_covered_images": int(np.sum(truth["cloud_transmittance"] < 0.5)),
              "scale": s.name, "seed": seed}
    if atlases:
        report["textures"] = atlases
        facts["textures"] = atlases
    return _SceneFiles(s, seed, date, times, chunks, ground, filler, images, truth, facts), report
