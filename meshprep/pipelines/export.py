"""``meshprep export``: a baked package as a standard glTF with one time's light (or the day's
mean) baked into its vertex colours, unlit (:mod:`meshprep.runtime.export`)."""

from meshprep.core.clock import parse_hhmm
from meshprep.formats.gltf import glb_json
from meshprep.infra.errors import InputError


def parse_time(text):
    """One local time "HH:MM" (checked)."""
    text = str(text).strip()
    parse_hhmm(text, "--time")
    return text


class LitModel:
    """What ``export`` writes: glTF meshes, the origin and the extras of the package's file."""

    def __init__(self, meshes, origin, extras):
        self.meshes, self.origin, self.extras = meshes, origin, extras

    def write(self, path):
        from meshprep.formats.gltf import write_glb

        write_glb(path, self.meshes, origin=self.origin, extras=self.extras, unlit=True)
        return path


def export_stage(inputs, params, progress):
    """inputs: ``package``; outputs: ``model`` (a GLB, :class:`LitModel`)."""
    from meshprep.runtime.export import export_package

    package = inputs["package"]
    if (params["time"] is None) == (not params["day_mean"]):
        raise InputError("give --time HH:MM (the light of that time) or --day-mean (the day's mean light), one of them")
    if params["day_mean"] and params["exposure"] is not None:
        raise InputError("--exposure fixes one time's exposure; the day's mean is every entry at its own (give --time "
                         "HH:MM with --exposure, or --day-mean alone)")
    meshes, what, report = export_package(package, params["time"], params["day_mean"], params["exposure"], progress)
    glb = package.folder / "baked.glb"
    info = glb_json(glb).get("asset", {}).get("extras", {}).get("meshprep", {}) if glb.is_file() else {}
    extras = {k: v for k, v in info.items() if k not in ("frame", "origin_enu")}
    extras["light"] = {**what, "package": str(package.folder), "shown_by": "KHR_materials_unlit: COLOR_0 (linear) "
                       "x baseColorTexture x baseColorFactor, as meshprep render draws it"}
    return {"model": LitModel(meshes, info.get("origin_enu"), extras)}, report


def export_summary(r):
    what = (f"the light of {r['time']} (lapse entry {r['time_local']})" if r["light"] == "time"
            else f"the day's mean light ({r['entries']} entries)")
    line = f"{r['output_triangles']:,} triangles in {r['buffers']} buffers with {what}, unlit"
    e = r.get("textured_vertex_error")
    if e:
        line += f"; textured colour within {e['max_255']:.2f}/255 of render's at the vertices (mean {e['mean_255']:.2f})"
    e = r.get("untextured_face_centre_error")
    if e:
        line += f"; untextured {e['mean_255']:.2f}/255 mean at face centres"
    return line
