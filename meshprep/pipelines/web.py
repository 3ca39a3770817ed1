"""``meshprep web`` and ``serve``: the baked package as a static site that a browser opens —
the virtual window in WebGL 2 (meshprep/runtime/web/viewer.js) — and a localhost server for it that
can push head-tracker positions."""

import json
import os
import shutil
import sys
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
    viewer.js, baked.glb (the package's, byte for byte; a compressed one too: the page
    decodes EXT_meshopt_compression and KHR_mesh_quantization), lapse.json, scene.json and
    the sky images."""
    t0 = time.perf_counter()
    package, given = inputs["package"], inputs.get("scene")
    scene = view_of(package, given)
    glb = Path(package.folder) / "baked.glb"
    doc = _glb_json(glb)
    required = doc.get("extensionsRequired") or []
    unknown = sorted(set(required) - {"EXT_meshopt_compression", "KHR_mesh_quantization"})
    if unknown:
        raise InputError(f"{glb}: needs {', '.join(unknown)}, which meshprep does not read")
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
        shutil.copyfile(glb, folder / "baked.glb")  # as it is: the page decodes a compressed one itself
        write_text(folder / "lapse.json", json.dumps(package.lapse, indent=1) + "\n")
        write_text(folder / "scene.json", json.dumps(scene_doc, indent=1) + "\n")

    report = {"stage": "web", "input_triangles": package.triangles, "output_triangles": package.triangles,
              "buffers": len(package.buffers), "entries": len(package.lapse["entries"]),
              "textured_buffers": sum(1 for b in package.buffers if b.get("texture") is not None),
              "glb_bytes": glb.stat().st_size, "glb_compressed": bool(required), "windows": [w.name for w in scene.windows],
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


class HeadStream:
    """Head positions read once from a stream (standard input) by one thread and handed to
    every client: each client gets the latest position when it connects and every line read
    after, so two pages never split the stream between them. A line that is not ``x y z``
    ends the stream for every client (``error`` says why)."""

    def __init__(self, lines):
        import threading

        self.lines, self.error, self.done = [], None, False
        self.cond = threading.Condition()
        threading.Thread(target=self._read, args=(lines,), name="meshprep-heads", daemon=True).start()

    def _read(self, lines):
        try:
            for p in lines:
                with self.cond:
                    self.lines.append(p)
                    self.cond.notify_all()
        except InputError as exc:
            self.error = str(exc)
            print(f"meshprep serve: --heads -: {exc}", file=sys.stderr, flush=True)
        finally:
            with self.cond:
                self.done = True
                self.cond.notify_all()

    def follow(self):
        """The latest position, then each new one as it is read, until the stream ends."""
        with self.cond:
            k = max(len(self.lines) - 1, 0)
        while True:
            with self.cond:
                while k >= len(self.lines) and not self.done:
                    self.cond.wait(1.0)
                if k >= len(self.lines):
                    return
                p = self.lines[k]
            k += 1
            yield p


#: the names a browser on this machine gives the server in its Host header
LOCAL_HOSTS = ("127.0.0.1", "localhost", "[::1]")


def make_server(site, port=8000, heads=None, interval=1 / 30):
    """A ThreadingHTTPServer on 127.0.0.1:``port`` serving ``site``; ``/heads`` is a
    server-sent event stream of the ``heads`` positions (one event per line, ``interval``
    seconds apart from a file; as they come from standard input, to every client: a
    :class:`HeadStream`) where given. Returns the server (``serve_forever`` it).

    It answers only requests whose Host header names this machine (a page of another site
    cannot reach it through a name that resolves here: DNS rebinding), serves only regular
    files inside the site (no folder listings, no dot-files, no symbolic link leading out of
    it: 404), and answers a malformed request with 400 (no traceback)."""
    import functools
    import http.server
    import urllib.parse

    site = check_site(site)
    root = Path(os.path.realpath(site))
    track = stream = None
    if heads is not None:
        if heads == "-":
            stream = HeadStream(heads_lines("-"))
        else:
            track = [p for p in heads_lines(heads)]

    class Handler(http.server.SimpleHTTPRequestHandler):
        extensions_map = {**http.server.SimpleHTTPRequestHandler.extensions_map, ".js": "text/javascript",
                          ".glb": "model/gltf-binary", ".json": "application/json"}

        def log_message(self, *args):  # quiet: the command prints where it serves
            pass

        def _host_ok(self):
            host = (self.headers.get("Host") or "").strip().lower()
            name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
            return name in LOCAL_HOSTS

        def _allowed(self):
            """The file the request names, if it is a regular file inside the site reached by
            no dot-name; else None."""
            path = urllib.parse.unquote(self.path.split("?", 1)[0].split("#", 1)[0])
            if "\x00" in path:
                raise ValueError("a NUL byte in the path")
            parts = [x for x in path.split("/") if x]
            if any(x.startswith(".") for x in parts):
                return None
            target = Path(os.path.realpath(root.joinpath(*parts))) if parts else root / "index.html"
            if target != root and root not in target.parents:
                return None
            return target if target.is_file() else None

        def do_GET(self):
            self._answer(head=False)

        def do_HEAD(self):
            self._answer(head=True)

        def _answer(self, head):
            try:
                if not self._host_ok():
                    self.send_error(403, "this server answers requests to 127.0.0.1 or localhost only")
                    return
                if self.path.split("?")[0] == "/heads" and not head:
                    return self._heads()
                if self._allowed() is None:
                    self.send_error(404, "no such file in the site")
                    return
                if head:
                    super().do_HEAD()
                else:
                    super().do_GET()
            except (ValueError, UnicodeError):
                self.send_error(400, "malformed request")
            except (BrokenPipeError, ConnectionResetError):
                pass
            except OSError:  # a name the file system refuses (too long, ...): not a file of the site
                self.send_error(404, "no such file in the site")

        def list_directory(self, path):  # never a listing
            self.send_error(404, "no such file in the site")
            return None

        def _heads(self):
            if heads is None:
                self.send_error(404, "no head tracker: start meshprep serve with --heads FILE|-")
                return
            self.send_response(200)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-cache")
            self.end_headers()
            try:
                if stream is not None:
                    for p in stream.follow():
                        self.wfile.write(f"data: {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}\n\n".encode())
                        self.wfile.flush()
                    if stream.error is not None:
                        self.wfile.write(f"event: error\ndata: {stream.error}\n\n".encode())
                        self.wfile.flush()
                    return
                for p in track:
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
