"""Does Blender import a meshprep GLB upright, with the bake's attributes?

Run with Blender's Python module (``bpy``, on PyPI; about 400 MB, so not a test dependency):

    python3 -m venv /tmp/bpyenv && /tmp/bpyenv/bin/pip install bpy
    /tmp/bpyenv/bin/python bench/blender_check.py OUTDIR/bake/baked.glb

Imports the file with Blender's glTF importer into an empty scene and prints one JSON line:
Blender's version, per mesh object its attribute names and vertex count, and the imported
model's extent and minimum corner in Blender's frame (z up). Upright means the model's height
is Blender's z extent; the bake is kept when ``_SHADOWMASK`` and ``_SHTRANSFER`` are among
the attributes.
"""

import json
import sys

import bpy


def main(path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=path)
    out = {"blender": bpy.app.version_string, "objects": []}
    lo, hi = [1e30] * 3, [-1e30] * 3
    for o in bpy.context.scene.objects:
        if o.type != "MESH":
            continue
        mw = o.matrix_world
        for v in o.data.vertices:
            w = mw @ v.co
            for k in range(3):
                lo[k], hi[k] = min(lo[k], w[k]), max(hi[k], w[k])
        out["objects"].append({"name": o.name, "vertices": len(o.data.vertices),
                               "attributes": sorted(a.name for a in o.data.attributes if not a.name.startswith("."))})
    out["extent_xyz"] = [h - l for h, l in zip(hi, lo)]
    out["min_xyz"] = lo
    out["bake_kept"] = all({"_SHADOWMASK", "_SHTRANSFER"} <= set(o["attributes"]) for o in out["objects"])
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1])
