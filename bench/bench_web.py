"""The web viewer in headless Chromium (Debian's, driven by Playwright; WebGL 2 on SwiftShader,
the CPU: software rendering, as in CI): load time and frames per second per package.

    python bench/bench_web.py --package RUN/bake --scene scene.toml [--package ... --scene ...]
        [--size 1024x768] [--frames 30] [--out bench_web.json]

Each package is written as a site (`meshprep web`), served on localhost and opened; the page
reports its load time (fetch, parse, upload, first frame; in a fresh browser context, after
the browser's GPU process started) and the time per frame over
``--frames`` frames, each finished by the GPU (a pixel read back), both windows side by side —
once per ``--shadows`` mode, side by side in one browser: ``baked`` (the bake's bits per vertex,
the seed's), ``map`` (the sun's map per pixel, the default; drawn again every frame, since every
timed frame is another entry's sun), ``map:2048`` (a map of 2048 texels a side). With
``--baseline REV`` the site as the project at git revision REV wrote it (its viewer and
shaders, from a temporary worktree) is timed beside them, as mode ``REV``: today's against
before, in one run.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--package", action="append", required=True)
    ap.add_argument("--scene", action="append", required=True)
    ap.add_argument("--size", default="1024x768")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--shadows", default="baked,map,map:2048", help="the modes timed, comma-separated")
    ap.add_argument("--baseline", default=None, help="a git revision whose site is timed beside the modes")
    ap.add_argument("--repeat", type=int, default=3,
                    help="every mode timed this many times, interleaved; the best of each is reported")
    ap.add_argument("--out", default="bench_web.json")
    args = ap.parse_args(argv)
    if len(args.package) != len(args.scene):
        sys.exit("give one --scene per --package")
    from playwright.sync_api import sync_playwright

    from meshprep.pipelines.web import make_server

    chromium = shutil.which("chromium")
    if chromium is None:
        sys.exit("no chromium: apt-get install chromium")
    work = Path(tempfile.mkdtemp(prefix="meshprep-bench-web-"))
    rows = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=ARGS)
        warm = browser.new_page()  # start the browser's GPU process (SwiftShader) before any timing
        warm.set_content("<canvas id=c></canvas><script>document.getElementById('c').getContext('webgl2')</script>")
        warm.close()
        for k, (package, scene) in enumerate(zip(args.package, args.scene)):
            site = work / f"site{k}"
            subprocess.run([sys.executable, "-m", "meshprep", "-q", "web", package, "--scene", scene, "-o", str(site)],
                           check=True)
            servers = {None: make_server(site, 0)}
            if args.baseline:  # the same package as the project at that revision writes its site
                old = work / f"old{k}"
                subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach", str(old), args.baseline],
                               check=True)
                try:
                    subprocess.run([sys.executable, "-m", "meshprep", "-q", "web", package, "--scene", scene, "-o",
                                    str(work / f"oldsite{k}")], check=True, cwd=old,
                                   env={**os.environ, "PYTHONPATH": str(old)})
                finally:
                    subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)], check=True)
                servers[args.baseline] = make_server(work / f"oldsite{k}", 0)
            for server in servers.values():
                threading.Thread(target=server.serve_forever, daemon=True).start()
            for mode in (args.shadows.split(",") + ([args.baseline] if args.baseline else [])) * args.repeat:
                shadows, _, texels = mode.partition(":")
                server = servers[args.baseline if mode == args.baseline else None]
                query = (f"?time=13:00&size={args.size}" + ("" if mode == args.baseline else f"&shadows={shadows}")
                         + (f"&shadowmap={texels}" if texels else ""))
                context = browser.new_context()  # a fresh cache: the package is fetched, not reused
                page = context.new_page()
                page.goto(f"http://127.0.0.1:{server.server_address[1]}/index.html{query}")
                page.wait_for_function("document.body.dataset.state !== 'loading'", timeout=600_000)
                if page.evaluate("document.body.dataset.state") != "ready":
                    sys.exit(f"{package}: {page.evaluate('window.meshprepError')}")
                load = page.evaluate("window.meshprep.loadSeconds")
                ms = page.evaluate(f"window.meshprep.timing({args.frames})")
                tris = page.evaluate("window.meshprep.triangles")
                views = len(page.evaluate("window.meshprep.views()"))
                rows.append({"package": str(package), "shadows": mode, "triangles": int(tris),
                             "glb_bytes": (site / "baked.glb").stat().st_size, "load_seconds": round(load, 3),
                             "ms_per_frame": round(ms, 2), "frames_per_second": round(1000.0 / ms, 2), "views": views,
                             "size": args.size,
                             "renderer": "headless Chromium, WebGL 2 on SwiftShader (software, the CPU)"})
                context.close()
            for server in servers.values():
                server.shutdown()
                server.server_close()
        browser.close()
    shutil.rmtree(work, ignore_errors=True)
    best = {}  # per package and mode, the best of the repeats (the machine is shared: noise only slows)
    for r in rows:
        key = (r["package"], r["shadows"])
        if key not in best or r["frames_per_second"] > best[key]["frames_per_second"]:
            best[key] = r
    modes = args.shadows.split(",") + ([args.baseline] if args.baseline else [])
    summary = []
    for package in args.package:
        base = best[str(package), modes[0]]["frames_per_second"]
        for mode in modes:
            b = best[str(package), mode]
            summary.append({"package": str(package), "shadows": mode, "best_frames_per_second": b["frames_per_second"],
                            f"over_{modes[0]}": round(b["frames_per_second"] / base, 3), "repeats": args.repeat})
    Path(args.out).write_text(json.dumps({"runs": rows, "best": summary}, indent=1) + "\n")
    print(f"{'package':40s} {'shadows':>9s} {'triangles':>10s} {'GLB MB':>7s} {'load s':>7s} {'fps':>6s}")
    for r in rows:
        print(f"{r['package'][-40:]:40s} {r['shadows']:>9s} {r['triangles']:10,d} {r['glb_bytes'] / 1e6:7.1f} "
              f"{r['load_seconds']:7.2f} {r['frames_per_second']:6.2f}  ({r['views']} views of {r['size']})")
    for r in summary:
        print(f"best of {r['repeats']}: {r['package'][-40:]:40s} {r['shadows']:>9s} {r['best_frames_per_second']:6.2f} "
              f"frames/s, {r[f'over_{modes[0]}']:.2f}x {modes[0]}")


if __name__ == "__main__":
    main()
