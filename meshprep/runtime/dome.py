"""What a baked package keeps of its scene, so that it draws the same frames wherever it is
copied: the room box, the windows and the sky dome of every lapse entry (``scene.json`` and
``sky/`` in the package folder, written by bake).

The dome is the image the runtimes draw around the eye: the entry's probe (equirect probes
only; an angular probe is not drawn as a dome), stored as RGBE texels in a PNG — exact for a
Radiance file's values, which are RGBE already — at its own size up to :data:`DOME_WIDTH`
pixels wide (wider probes are halved, 2 x 2 box filter, down to it); or, for a scene without
probes, the clear-sky model's image at the entry's sun, made again from the entry and the
turbidity the package keeps (:func:`meshprep.sky.skymodel.clear_sky_image`).
"""

import json
from pathlib import Path

import numpy as np

from meshprep.core.room import RoomBox, Window
from meshprep.formats.probes import from_rgbe, read_probe, to_rgbe
from meshprep.infra.errors import InputError
from meshprep.sky.skymodel import clear_sky_image

#: the widest dome image a package keeps [pixels]; wider probes are halved down to it
DOME_WIDTH = 1024
#: the clear-sky model's dome image [pixels], as the renderer has always drawn it
MODEL_SIZE = (512, 256)
#: the file of a package that holds its scene
SCENE_FILE = "scene.json"


def halved(image, width):
    """``image`` box-filtered by halves (2 x 2) while wider than ``width`` and of even size."""
    image = np.asarray(image, np.float32)
    while image.shape[1] > width and image.shape[0] % 2 == 0 and image.shape[1] % 2 == 0:
        image = 0.25 * (image[0::2, 0::2] + image[1::2, 0::2] + image[0::2, 1::2] + image[1::2, 1::2])
    return image


def scene_document(scene):
    """The room box, the windows and the site of ``scene`` as the package keeps them
    (floats written in full: read back, they are the manifest's)."""
    return {
        "name": scene.site.name, "date": scene.day.isoformat(),
        "room": {"min": [float(x) for x in scene.room.min], "max": [float(x) for x in scene.room.max]},
        "windows": [{"name": w.name, "origin": [float(x) for x in w.origin], "u": [float(x) for x in w.u],
                     "v": [float(x) for x in w.v], "pixels": [int(p) for p in w.pixels]} for w in scene.windows],
    }


def dome_files(scene, lapse, progress=None):
    """The dome of every entry of ``lapse`` for the package: (the ``sky`` document — its
    ``source`` and, for probes, each entry's image file or None —, {file name: PNG bytes}).
    Entries that share a probe share its file; the probes are read one at a time."""
    import imagecodecs

    sky = scene.sky
    entries = lapse["entries"]
    if sky is None:
        return {"source": "model", "turbidity": float(scene.clear_sky.turbidity), "size": list(MODEL_SIZE)}, {}
    if sky.mapping != "equirect":
        return {"source": "none", "why": f"{sky.mapping} probes are not drawn as a dome"}, {}
    files, names, done = {}, [], {}
    for e in entries:
        k = int(e.get("sky_image_index", -1))
        if k not in done:
            if 0 <= k < len(sky.probes):
                image = halved(read_probe(sky.probes[k]), DOME_WIDTH)
                done[k] = f"sky/dome_{len(files):03d}.png"
                files[done[k]] = imagecodecs.png_encode(to_rgbe(image))
            else:
                done[k] = None
            if progress is not None:
                progress()
        names.append(done[k])
    return {"source": "probes", "images": names}, files


class PackageScene:
    """The scene as a package keeps it: ``room`` (:class:`~meshprep.core.room.RoomBox`),
    ``windows`` (:class:`~meshprep.core.room.Window`), ``name``, ``date`` and the sky dome
    (:meth:`dome`)."""

    def __init__(self, doc, folder, lapse, files=None):
        self.folder = Path(folder)
        self.files = files  # {name: PNG bytes} where the images are in memory (a package just written)
        self.name = doc.get("name", "")
        self.date = doc.get("date", "")
        self.room = RoomBox(np.asarray(doc["room"]["min"], np.float64), np.asarray(doc["room"]["max"], np.float64))
        self.windows = [Window(np.asarray(w["origin"], np.float64), np.asarray(w["u"], np.float64),
                               np.asarray(w["v"], np.float64), tuple(int(p) for p in w["pixels"]), w["name"])
                        for w in doc["windows"]]
        self.sky = doc.get("sky", {"source": "none"})
        if self.sky.get("source") == "probes" and len(self.sky.get("images", [])) != len(lapse["entries"]):
            raise InputError(f"{self.folder / SCENE_FILE}: its sky names {len(self.sky.get('images', []))} images "
                             f"for {len(lapse['entries'])} lapse entries; bake the package again")

    @classmethod
    def load(cls, folder, lapse):
        """The package's scene, or None where the package has none (baked before packages
        kept their scene)."""
        path = Path(folder) / SCENE_FILE
        if not path.is_file():
            return None
        try:
            doc = json.loads(path.read_text())
            return cls(doc, folder, lapse)
        except (ValueError, UnicodeDecodeError, KeyError, TypeError, IndexError) as exc:
            raise InputError(f"{path}: not a package's scene ({exc.__class__.__name__}: {exc}); bake the package "
                             "again") from None

    def dome(self):
        """A callable: lapse entry -> its dome image ((H, W, 3) float32, linear) or None; one
        image decoded at a time (a day of probes is large)."""
        return Dome(self.sky, self.folder, self.files)


class Dome:
    """The dome image of a lapse entry from a package's ``sky`` document (see the module)."""

    def __init__(self, sky, folder, files=None):
        self.sky = sky
        self.folder = Path(folder)
        self.files = files or {}
        self.cache = {}

    def key(self, entry):
        """What names ``entry``'s image: entries with one key share one image (None: no dome)."""
        source = self.sky.get("source")
        if source == "model":
            return ("model", entry["index"])
        return self.sky["images"][entry["index"]] if source == "probes" else None

    def __call__(self, entry):
        source = self.sky.get("source")
        if source == "model":
            key = ("model", entry["index"])
            if key not in self.cache:
                w, h = self.sky.get("size", MODEL_SIZE)
                image = clear_sky_image(entry["sun_direction_enu"], entry["sun_irradiance_rgb"], w, h,
                                        self.sky["turbidity"])
                self.cache = {key: image.astype(np.float32)}
            return self.cache[key]
        if source != "probes":
            return None
        name = self.sky["images"][entry["index"]]
        if name is None:
            return None
        if name not in self.cache:
            self.cache = {name: read_dome(self.folder / name, self.files.get(name))}
        return self.cache[name]


def read_dome(path, data=None):
    """A dome image ((H, W, 3) float32) from the RGBE PNG ``path`` (or its bytes ``data``)."""
    import imagecodecs

    path = Path(path)
    try:
        texels = imagecodecs.png_decode(path.read_bytes() if data is None else data)
    except FileNotFoundError:
        raise InputError(f"{path}: missing from the package (its scene.json names it); bake the package again") \
            from None
    except Exception as exc:  # imagecodecs raises its own error types
        raise InputError(f"{path}: not a readable PNG ({exc})") from None
    if texels.ndim != 3 or texels.shape[2] != 4 or texels.dtype != np.uint8:
        raise InputError(f"{path}: not an RGBE dome image (8-bit RGBA), got {texels.shape} {texels.dtype}")
    return from_rgbe(texels)


class NoDome:
    """No sky dome: the runtimes draw the model on black."""

    def key(self, entry):
        return None

    def __call__(self, entry):
        return None
