"""``meshprep web`` and ``serve``: the baked package as a static site that a browser opens —
the virtual window in WebGL 2 (meshprep/runtime/web/viewer.js) — and a localhost server for it that
can push head-tracker positions."""

import json
import shutil
import time
from pathlib import Path

from meshprep.formats.gltf import glb_json as _glb_json
from meshprep.formats.probes import to_rgbe
from meshprep.infra.errors import InputError
from meshprep.pipelines.artefacts import FolderContent, check_site
from meshprep.pipelines.render import dome_of, dome_source, view_of
from meshprep.runtime.dome import halved
from meshprep.runtime.shaders import javascript_module

#: the viewer's own files, shipped with the package
ASSETS = Path(__file__).resolve().parents[1] / "runtime" / "web"  # the viewer's files


#: the eye is kept this far inside the room box's faces [m] (a window in a face needs the eye
#: in front of it)
EYE_MARGIN_M = 0.01


def site_scene(scene, period_s=30.0):
    """scene.json: what the viewer needs of the manifest (or of the scene a package keeps) —
    the room box, the windows (origin, u, v, their normal into the room, pixels) and the
    navigator's configuration."""
    if hasattr(scene, "site"):  # a manifest
        name, date = scene.site.name, scene.day.isoformat()
    else:  # the scene a package keeps (meshprep.runtime.dome.PackageScene)
        name, date = scene.name, scene.date
    return {
        "name": name, "date": date,
        "room": {"min": [float(x) for x in scene.room.min], "max": [float(x) for x in scene.room.max],
                 "center": [float(x) for x in scene.room.center], "margin": EYE_MARGIN_M},
        "windows": [{"name": w.name, "origin": [float(x) for x in w.origin], "u": [float(x) for x in w.u],
                     "v": [float(x) for x in w.v], "normal": [float(x) for x in w.normal],
                     "pixels": [int(p) for p in w.pixels]} for w in scene.windows],
        "navigator": {"period_s": float(period_s), "loop": True},
    }


def web_stage(inputs, params, progress):
    """inputs: ``package`` (checked: it must load), ``scene``; outputs: ``site`` — index.html,
    viewer.js, baked.glb (the package's, byte for byte; a compressed one decoded: the
    viewer reads plain GLB), lapse.json, scene.json and the sky images."""
    t0 = time.perf_counter()
    package, given = inputs["package"], inputs.get("scene")
    scene = view_of(package, given)
    glb = Path(package.folder) / "baked.glb"
    doc = _glb_json(glb)
    required = doc.get("extensionsRequired") or []
    unknown = sorted(set(required) - {"EXT_meshopt_compression", "KHR_mesh_quantization"})
    if unknown:
        raise InputError(f"{glb}: needs {', '.join(unknown)}, which meshprep does not read")
    decoded = bool(required)  # the viewer reads plain GLB: a compressed package is decoded here
    scene_doc = site_scene(scene, params["period"])
    with progress.task("sky images", total=len(package.lapse["entries"])) as advance:
        skies, names = sky_images(dome_of(package, given), package.lapse, advance)
    scene_doc["sky"] = names

    def write(folder):
        from meshprep.infra.atomic import write_bytes, write_text

        for name in ("index.html", "viewer.js"):
            write_bytes(folder / name, (ASSETS / name).read_bytes())
        write_text(folder / "shaders.js", javascript_module())  # the renderer's shaders, in GLSL ES
        if skies:
            (folder / "sky").mkdir()
        for name, data in skies.items():
            write_bytes(folder / name, data)
        if decoded:
            from meshprep.formats.gltf import read_glb, write_glb

            meshes = read_glb(glb)
            extras = doc.get("asset", {}).get("extras", {}).get("meshprep", {})
            write_glb(folder / "baked.glb", meshes, origin=extras.get("origin_enu"),
                      extras={k: v for k, v in extras.items() if k not in ("frame", "origin_enu")} or None)
        else:
            shutil.copyfile(glb, folder / "baked.glb")
        write_text(folder / "lapse.json", json.dumps(package.lapse, indent=1) + "\n")
        write_text(folder / "scene.json", json.dumps(scene_doc, indent=1) + "\n")

    report = {"stage": "web", "input_triangles": package.triangles, "output_triangles": package.triangles,
              "buffers": len(package.buffers), "entries": len(package.lapse["entries"]),
              "textured_buffers": sum(1 for b in package.buffers if b.get("texture") is not None),
              "glb_bytes": glb.stat().st_size, "glb_decoded": decoded, "windows": [w.name for w in scene.windows],
              "scene_from": "scene" if given is not None else "package", "sky_dome_from": dome_source(package, given),
              "sky_images": len(skies), "sky_bytes": int(sum(len(d) for d in skies.values())),
              "period_s": float(params["period"]), "seconds": round(time.perf_counter() - t0, 3)}
    return {"site": FolderContent(write)}, report


def web_summary(r):
    return (f"{r['input_triangles']:,} triangles in {r['buffers']} buffers, {r['entries']} lapse entries, "
            f"{len(r['windows'])} window(s); open it with `meshprep serve SITE`")


#: the sky dome's images in a site: equirect, at most this wide (the model's are drawn at it)
SKY_WIDTH = 256


def sky_images(skies, lapse, advance=None):
    """The dome's image per lapse entry, as the renderer draws it (``skies``,
    :func:`meshprep.pipelines.render.dome_of`): ({file name: RGBE PNG bytes}, [file name or None
    per entry]); entries that share an image share its file; images wider than
    :data:`SKY_WIDTH` are box-filtered down to it."""
    import imagecodecs

    files, names, done = {}, [], {}
    for e in lapse["entries"]:
        key = skies.key(e)
        if key not in done:
            image = skies(e)
            if image is None:
                done[key] = None
            else:
                name = f"sky/sky_{len(files):03d}.png"
                files[name] = imagecodecs.png_encode(to_rgbe(halved(image, SKY_WIDTH)))
                done[key] = name
        names.append(done[key])
        if advance:
            advance()
    return files, names


def heads_lines(source):
    """The ``x y z`` lines of a head-tracker file or stream (``-``: standard input), checked
    as :func:`meshprep.runtime.renderer.read_head_positions` checks them."""
    import sys

    from meshprep.runtime.renderer import read_head_positions

    if source == "-":
        yield from read_head_positions(sys.stdin)
        return
    path = Path(source)
    if not path.is_file():
        raise InputError(f"--heads {source}: no such file (one 'x y z' line per frame, or - for standard input)")
    try:
        with open(path, encoding="utf-8") as fh:
            yield from read_head_positions(fh)
    except InputError as exc:
        raise InputError(f"--heads {source}: {exc}") from None
    except UnicodeDecodeError:
        raise InputError(f"--heads {source}: not UTF-8 text (one 'x y z' line per frame)") from None


def make_server(site, port=8000, heads=None, interval=1 / 30):
    """A ThreadingHTTPServer on 127.0.0.1:``port`` serving ``site``; ``/heads`` is a
    server-sent event stream of the ``heads`` positions (one event per line, ``interval``
    seconds apart) where given. Returns the server (``serve_forever`` it)."""
    import functools
    import http.server

    site = check_site(site)
    track = None
    if heads is not None:
        track = [p for p in heads_lines(heads)] if heads != "-" else None

    class Handler(http.server.SimpleHTTPRequestHandler):
        extensions_map = {**http.server.SimpleHTTPRequestHandler.extensions_map, ".js": "text/javascript",
                          ".glb": "model/gltf-binary", ".json": "application/json"}

        def log_message(self, *args):  # quiet: the command prints where it serves
            pass

        def do_GET(self):
            if self.path.split("?")[0] == "/heads":
                return self._heads()
            return super().do_GET()

        def _heads(self):
            if heads is None:
                self.send_error(404, "no head tracker: start meshprep serve with --heads FILE|-")
                return
            self.send_response(200)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-cache")
            self.end_headers()
            source = track if track is not None else heads_lines("-")
            try:
                for p in source:
                    self.wfile.write(f"data: {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}\n\n".encode())
                    self.wfile.flush()
                    time.sleep(interval)
            except (BrokenPipeError, ConnectionResetError):
                pass

    handler = functools.partial(Handler, directory=str(site))
    try:
        return http.server.ThreadingHTTPServer(("127.0.0.1", int(port)), handler)
    except OSError as exc:
        raise InputError(f"--port {port}: cannot listen on 127.0.0.1:{port} ({exc.strerror}); choose another port") \
            from None


def serve_stage(inputs, params, progress):
    """Serve the site on localhost until interrupted (Ctrl-C). No outputs."""
    server = make_server(inputs["site"], params["port"], params["heads"])
    host, port = server.server_address[:2]
    print(f"meshprep serve: http://{host}:{port}/ (Ctrl-C to stop)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return {}, {"stage": "serve", "input_triangles": 0, "output_triangles": 0, "port": port, "seconds": 0.0}
