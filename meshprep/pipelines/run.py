"""``meshprep run``: every stage of the registry's pipeline in order, each run once and
cached under a content hash of its inputs and parameters, each taking the artefacts its
upstream stages wrote (:mod:`meshprep.pipelines.stages` draws the graph).

A stage's key (:func:`~meshprep.pipelines.registry.stage_key`) covers its name, the code
version, its parameters (those that change results: not the thread count) and, per input,
the key of the stage that wrote it or the content digests of the scene's files it reads
(the manifest, the chunks, the ground, the filler, the probes, with the mesh units). A
stage's folder is complete when its ``.key`` file (written last) holds the key and every
file recorded in its ``.files.json`` (each file's size and BLAKE2b digest, taken as it was
written) is there, unchanged; a rerun skips it (a truncated, edited or missing file reruns
the stage, and the run's report says which file and why), an interrupted run reruns only the stages without a matching key, and a changed
parameter reruns the stage that takes it and the stages downstream. Files are hashed by
content (BLAKE2b), remembered by (size, mtime) in ``.meshprep-hashes.json`` so that an
unchanged file is not read twice.

An artefact is handed on as stored (:mod:`meshprep.pipelines.artefacts`): from memory when
its stage just ran, from its folder when the stage came from the cache — the same values
either way.
"""

import hashlib
import json
import logging
import os
import re
import shutil
import time
from pathlib import Path

from meshprep.formats.manifest import load_scene
from meshprep.infra.atomic import write_errors, write_text
from meshprep.infra.errors import InputError
from meshprep.infra.guard import (
    LOCK_NAME,
    RUN_MARKER,
    RunLock,
    check_overlap,
    check_replaceable,
    write_marker,
)
from meshprep.infra.progress import Silent
from meshprep.pipelines import artefacts
from meshprep.pipelines.artefacts import KINDS
from meshprep.pipelines.registry import run_params, stage_key

log = logging.getLogger("meshprep.run")

#: bump when a stage's code changes what it writes, so that old caches are not reused
CODE_VERSION = "7"  # 7: atlases mipmapped in the renderer; 6: _ALBEDO on textured primitives, one atlas per buffers folder, frames at the window's aspect


def _digest(path):
    h = hashlib.blake2b(digest_size=20)
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 23), b""):
            h.update(block)
    return h.hexdigest()


class FileHashes:
    """Content digests of files, remembered by (size, mtime) between runs."""

    def __init__(self, path):
        self.path = Path(path)
        try:
            self.known = json.loads(self.path.read_text())
        except (FileNotFoundError, ValueError):
            self.known = {}

    def __call__(self, p):
        p = Path(p).resolve()
        st = p.stat()
        stamp = [st.st_size, st.st_mtime_ns]
        hit = self.known.get(str(p))
        if hit and hit[0] == stamp:
            return hit[1]
        digest = _digest(p)
        self.known[str(p)] = [stamp, digest]
        return digest

    def remember(self, folder, files):
        """The digests of ``files`` ({path in ``folder``: [size, digest]}), just taken, kept
        by the files' (size, mtime) as they are now."""
        for rel, (_, digest) in files.items():
            p = (Path(folder) / rel).resolve()
            st = p.stat()
            self.known[str(p)] = [[st.st_size, st.st_mtime_ns], digest]

    def save(self):
        write_text(self.path, json.dumps(self.known, indent=0) + "\n")


class Store:
    """The run's artefacts: the scene's parts (read once each), and each stage's outputs —
    as stored, from memory when the stage ran now, read from its folder when it was cached."""

    def __init__(self, scene, out, hashes, registry, progress):
        self.scene, self.out, self.hashes, self.registry = scene, out, hashes, registry
        self.progress = progress
        self.keys = {}  # stage -> key
        self.off = set()  # stages that do not run (``when`` off): their outputs are their inputs
        self.fresh = {}  # stage -> {output: stored value}
        self.loaded = {}
        self.parts = {}
        self.rerun = {}  # stage -> why its cached folder was not reused
        self.images = {}  # digest -> an atlas file a stage folder of the run holds (linked, not copied)

    def digest(self, ref, sections=None):
        """The key of an upstream reference: a stage's key, or the scene files' digests (of the
        manifest: of the ``sections`` of it that the stage reads, where the port says)."""
        if ref == "scene":
            if sections is None:
                return self.hashes(self.scene.path)
            import tomllib

            raw = tomllib.loads(self.scene.path.read_text(encoding="utf-8"))
            return json.dumps({k: raw.get(k) for k in sections}, sort_keys=True, default=str)
        if ref.startswith("scene."):
            part = ref.split(".", 1)[1]
            return [self.scene.model.units] + [self.hashes(p) for p in artefacts.scene_files(self.scene, part)]
        stage_name, name = ref.split(".")
        if stage_name in self.off:
            return self.digest(self.registry[stage_name].passed(name).upstream)
        return self.keys[stage_name]

    def get(self, ref):
        if ref == "scene":
            return self.scene
        if ref.startswith("scene."):
            part = ref.split(".", 1)[1]
            if part not in self.parts:
                self.parts[part] = artefacts.scene_part(self.scene, part, self.progress)
            return self.parts[part]
        stage_name, name = ref.split(".")
        if stage_name in self.off:
            return self.get(self.registry[stage_name].passed(name).upstream)
        if stage_name in self.fresh:
            return self.fresh[stage_name][name]
        if ref not in self.loaded:
            port = self.registry[stage_name].output(name)
            path = self.out / stage_name / port.file
            kind = KINDS[port.kind]
            self.loaded[ref] = kind.load(path) if (path.is_dir() if kind.folder else path.is_file()) else None
        return self.loaded[ref]


#: a stage folder's record of its files, written before its ``.key``: {path: [size, digest]}
FILES = ".files.json"




#: the files a stage folder may share with another stage folder of the run (atlases): by hard link
SHARED_SUFFIXES = (".jpg", ".jpeg", ".png")


def _link_images(tmp, images):
    """Each atlas in the partial stage folder ``tmp`` whose bytes another stage folder of the
    run holds (``images``: digest -> path) becomes a hard link to that file — one copy on disk
    however many stages carry the texture. Returns (files linked, bytes saved, {path in ``tmp``:
    digest} of the atlases, for :func:`_record_files`); a file system without hard links keeps
    the copies."""
    linked, saved, digests = 0, 0, {}
    for p in sorted(tmp.rglob("*")):
        if not p.is_file() or p.suffix.lower() not in SHARED_SUFFIXES:
            continue
        digest = digests[str(p.relative_to(tmp))] = _digest(p)
        other = images.get(digest)
        if other is None or not other.is_file() or other.stat().st_size != p.stat().st_size:
            continue
        link = p.with_name(p.name + ".link")
        try:
            os.link(other, link)
            os.replace(link, p)
        except OSError:
            link.unlink(missing_ok=True)
            continue
        linked, saved = linked + 1, saved + p.stat().st_size
    return linked, saved, digests


def _register_images(folder, files, images):
    """Remember the atlases of the complete stage folder ``folder`` ({path: [size, digest]})."""
    for rel, (_, digest) in files.items():
        if Path(rel).suffix.lower() in SHARED_SUFFIXES:
            images.setdefault(digest, Path(folder) / rel)


def _record_files(tmp, known=None):
    """The stage folder ``tmp``'s files (but its record and key) with their sizes and
    digests (``known``: {path: digest} already taken), written to :data:`FILES`; returns them."""
    known = known or {}
    files = {}
    for p in sorted(tmp.rglob("*")):
        if p.is_file() and p.name not in (FILES, ".key"):
            rel = str(p.relative_to(tmp))
            files[rel] = [p.stat().st_size, known[rel] if rel in known else _digest(p)]
    (tmp / FILES).write_text(json.dumps(files, indent=0, sort_keys=True) + "\n")
    return files


def _complete(folder, key, hashes=None):
    """Whether the stage folder holds ``key`` and every file it recorded, unchanged (sizes,
    then digests, remembered by ``hashes`` where the file is as it was). Returns (complete,
    why not: None where the key is missing or another)."""
    try:
        if (folder / ".key").read_text().strip() != key:
            return False, None
        files = json.loads((folder / FILES).read_text())
    except FileNotFoundError:
        return False, None
    except (OSError, ValueError, UnicodeDecodeError):
        return False, f"{folder.name}/{FILES} cannot be read"
    if not isinstance(files, dict):
        return False, f"{folder.name}/{FILES} cannot be read"
    for rel, (size, digest) in files.items():
        p = folder / rel
        try:
            st = p.stat()
        except OSError:
            return False, f"{folder.name}/{rel} is missing"
        if st.st_size != size:
            return False, f"{folder.name}/{rel} is {st.st_size:,} bytes, {size:,} when it was written"
        if (hashes(p) if hashes is not None else _digest(p)) != digest:
            return False, f"{folder.name}/{rel} changed since it was written"
    return True, None


def run_stage(stage, params, store, progress):
    """Run ``stage`` into ``out/<name>`` unless its key is already there; returns (report,
    ran: bool). Outputs are written in a partial folder that replaces the stage's folder
    once its ``.key`` is written."""
    out = store.out
    sources = {p.name: store.digest(p.upstream, p.sections) for p in stage.takes if p.upstream}
    key = stage_key(stage, params, sources, CODE_VERSION)
    store.keys[stage.name] = key
    folder = out / stage.name
    done, why = _complete(folder, key, store.hashes)
    if done:
        _register_images(folder, json.loads((folder / FILES).read_text()), store.images)
        return json.loads((folder / "report.json").read_text()), False
    if why is not None:  # the key is there, a file it covers is not as it was written
        log.warning("%s: its cached files are not as written (%s); running it again", stage.name, why)
        store.rerun[stage.name] = why
    inputs = {p.name: (store.get(p.upstream) if p.upstream else None) for p in stage.takes}
    tmp = out / f".{stage.name}.partial"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    from meshprep.infra.memory import PeakMemory

    try:
        with PeakMemory() as peak:
            outputs, report = stage.function(inputs, params, progress)
        report["peak_memory_mb"] = peak.mb  # the process's, while the stage ran (its inputs included)
        stored = {}
        for port in stage.writes:
            value = outputs.get(port.name)
            if value is None or port.file is None:
                stored[port.name] = None
                continue
            path = tmp / port.file if port.file else tmp
            stored[port.name] = KINDS[port.kind].save(value, path)
        linked, saved, digests = _link_images(tmp, store.images)
        if linked:  # atlases an earlier stage folder of the run holds: hard links to its files
            report["linked_files"] = {"files": linked, "bytes": saved}
        report["files"] = sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*") if p.is_file())
        with write_errors(folder / "report.json"):
            (tmp / "report.json").write_text(json.dumps(report, indent=2, default=str) + "\n")
            files = _record_files(tmp, digests)  # the digests a later run checks before it reuses the folder
            (tmp / ".key").write_text(key + "\n")  # last: the folder is complete
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)  # the stage's previous folder stays as it was
        raise
    # the complete folder replaces the old one by renames: a kill in between leaves one of them
    old = out / f".{stage.name}.old"
    if old.exists():
        shutil.rmtree(old)
    if folder.exists():
        folder.rename(old)
    tmp.rename(folder)
    shutil.rmtree(old, ignore_errors=True)
    store.hashes.remember(folder, files)  # the digests just taken, for the next run's check
    _register_images(folder, files, store.images)
    store.fresh[stage.name] = stored
    return report, True


def stage_params(registry, options):
    """Each run stage's parameters from ``options`` (by parameter name; unknown names are a
    TypeError, as for a function call), checked, with ``meshprep run``'s defaults."""
    known = {p.name for _, p, _ in run_params(registry)}
    unknown = set(options) - known
    if unknown:
        raise TypeError(f"run_pipeline() got unexpected option(s) {', '.join(sorted(unknown))}; it takes "
                        f"{', '.join(sorted(known))}")
    return {s.name: s.resolve({p.name: options.get(p.name) for p in s.params if p.run}, run=True)
            for s in registry.values() if s.in_run}


def run_paths(scene, out, stages):
    """What a run writes, as (label, path, is_folder), and what it reads."""
    writes = [(f"{s.name}'s folder", out / s.name, True) for s in stages]
    writes += [(name, out / name, False) for name in ("run_report.json", "report.md", ".meshprep-hashes.json",
                                                      RUN_MARKER, LOCK_NAME)]
    reads = [("the scene manifest", scene.path, False)]
    for part in artefacts.SCENE_PARTS:
        reads += [(f"the scene's {part}", f, False) for f in artefacts.scene_files(scene, part)]
    return writes, reads


def run_pipeline(scene_path, outdir, progress=None, registry=None, only=None, force=False, extra_outputs=(),
                 **options):
    """Every stage of the scene into ``outdir``; returns the run's report (and writes
    ``report.md`` and ``run_report.json`` there).

    ``options`` are ``meshprep run``'s, by parameter name (``random_rays``, ``validate``,
    ``transfer_rays``, ...): :func:`~meshprep.pipelines.registry.run_params` lists them. A
    parameter several stages share (``seed``, ``threads``) sets all of them. ``only`` stops
    after that stage.

    ``outdir`` must be new, empty or a run folder (:data:`~meshprep.infra.guard.RUN_MARKER`;
    ``force`` takes any folder), and no stage folder or file of the run may hold or be an
    input (:func:`~meshprep.infra.guard.check_overlap`), checked before any work; the folder is
    locked while the run writes it (:class:`~meshprep.infra.guard.RunLock`). ``extra_outputs``:
    (label, path) pairs the caller writes itself (``--report``), checked against the inputs too.
    """
    from meshprep.pipelines.stages import REGISTRY

    registry = REGISTRY if registry is None else registry
    progress = progress or Silent()
    t0 = time.perf_counter()
    params = stage_params(registry, options)
    from meshprep.core.rays import pin_library_threads

    pin_library_threads(options.get("threads"))
    scene = load_scene(scene_path)
    out = Path(outdir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    stages = [s for s in registry.values() if s.in_run]
    if only is not None:
        stages = stages[:[s.name for s in stages].index(only) + 1]
    check_replaceable(out, force, what="the run folder, -o", run=True)
    writes, reads = run_paths(scene, out, [s for s in registry.values() if s.in_run])
    check_overlap(writes + [(label, p, False) for label, p in extra_outputs if p], reads, own_run=out)
    out.mkdir(parents=True, exist_ok=True)
    from meshprep.infra.cluster import session

    with RunLock(out) as lock, session(options.get("scheduler")):  # one cluster for every stage that asks
        write_marker(out, run=True)
        hashes = FileHashes(out / ".meshprep-hashes.json")
        store = Store(scene, out, hashes, registry, progress)
        results = []
        try:
            for stage in stages:
                if not stage.enabled(params[stage.name]):  # off (refine without --refine): passed over
                    store.off.add(stage.name)
                    if (out / stage.name).is_dir():  # an earlier run's, which this run's files no longer come from
                        shutil.rmtree(out / stage.name)
                    continue
                t = time.perf_counter()
                report, ran = run_stage(stage, params[stage.name], store, progress)
                log.info("%s: %s in %.1f s", stage.name, "ran" if ran else "from the cache", time.perf_counter() - t)
                log.debug("%s: key %s, report %s", stage.name, store.keys[stage.name], json.dumps(report, default=str)[:400])
                results.append({"stage": stage.name, "ran": ran, "key": store.keys[stage.name],
                                "seconds": round(time.perf_counter() - t, 3), "report": report})
                if stage.name in store.rerun:
                    results[-1]["cache_not_reused"] = store.rerun[stage.name]
        finally:
            hashes.save()
        return _finish(scene, out, params, results, registry, t0, lock)


def _finish(scene, out, params, results, registry, t0, lock):
    run_report = {"stage": "run", "scene": str(scene.path), "options": params, "stages": results,
                  "input_triangles": results[0]["report"].get("input_triangles", 0),
                  "output_triangles": results[-1]["report"].get("output_triangles", 0),
                  "seconds": round(time.perf_counter() - t0, 3)}
    if lock.stale:
        run_report["stale_lock"] = lock.stale  # a killed run's lock, taken over
    write_text(out / "run_report.json", json.dumps(run_report, indent=2, default=str) + "\n")
    write_text(out / "report.md", markdown_report(run_report, out, registry))
    return run_report


def markdown_report(run_report, out, registry):
    """report.md: a row per stage (ran or cached, seconds, the stage's summary line), then
    every stage's pictures."""
    lines = [f"# meshprep run: {run_report['scene']}", "",
             f"{len(run_report['stages'])} stages in {run_report['seconds']:.1f} s "
             f"({sum(1 for s in run_report['stages'] if not s['ran'])} from the cache).", "",
             "| stage | status | seconds | peak MB | measured |", "|---|---|---|---|---|"]
    for s in run_report["stages"]:
        r = s["report"]
        summary = registry[s["stage"]].summary
        peak = r.get("peak_memory_mb")
        status = ("ran" if s["ran"] else "cached") + (f" ({s['cache_not_reused']})" if s.get("cache_not_reused") else "")
        lines.append(f"| {s['stage']} | {status} | {r.get('seconds', 0):.1f} | "
                     f"{peak if peak is not None else '-'} | {summary(r) if summary else ''} |")
    lines += [""]
    for s in run_report["stages"]:
        folder = out / s["stage"]
        # the stage's pictures, not the texture atlases its meshes carry (<stem>_atlas<k>.png)
        pics = sorted(p.name for p in folder.glob("*.png") if not re.fullmatch(r".+_atlas\d+\.png", p.name)) \
            if folder.exists() else []
        for name in pics:
            lines.append(f"![{s['stage']}: {name}]({s['stage']}/{name})")
            lines.append("")
    return "\n".join(lines) + "\n"
