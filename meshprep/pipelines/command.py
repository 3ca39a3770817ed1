"""One stage run as its command runs it: the inputs read from the files given, the ones not
given made by their upstream stages (in memory, through the same records ``meshprep run``
uses), the stage called once, its outputs written atomically. :mod:`meshprep.cli` parses
the command line into a call of :func:`run_command`; nothing here knows about click.
"""

import logging
from pathlib import Path

from meshprep.formats.meshio import companion_files
from meshprep.infra.errors import InputError
from meshprep.infra.progress import Silent
from meshprep.pipelines import artefacts
from meshprep.pipelines.artefacts import KINDS

log = logging.getLogger("meshprep.command")


class Resolver:
    """The inputs of one command: files given on the command line, the scene's parts, and
    the outputs of upstream stages run here (each at most once, with ``upstream_params``).
    An artefact the command was given stands for its upstream reference everywhere: when
    bake cuts the buffers itself, it cuts them from the mesh it was given."""

    def __init__(self, registry, scene=None, upstream_params=None, progress=None):
        self.registry = registry
        self.scene = scene
        self.upstream_params = upstream_params or {}
        self.progress = progress or Silent()
        self.known = {}  # upstream reference -> value given on the command line
        self.parts = {}
        self.outputs = {}
        self.reports = {}

    def part(self, name):
        if name not in self.parts:
            self.parts[name] = artefacts.scene_part(self.scene, name, self.progress)
        return self.parts[name]

    def source(self, port, owner):
        """The value of ``port`` (of stage ``owner``) from its upstream."""
        ref = port.upstream
        if ref is None:
            return None
        if ref in self.known:
            return self.known[ref]
        if ref == "scene" or ref.startswith("scene."):
            if self.scene is None:
                if port.required:
                    raise InputError(f"{owner}: no scene manifest to take {port.name} from")
                return None
            return self.scene if ref == "scene" else self.part(ref.split(".", 1)[1])
        stage_name, out_name = ref.split(".")
        if stage_name not in self.outputs:
            stage = self.registry[stage_name]
            params = stage.resolve(self.upstream_params.get(stage_name, {}), run=True)
            if not stage.enabled(params):  # a stage off unless asked (refine): what it would take stands for it
                return self.source(stage.passed(out_name), stage_name)
            inputs = {p.name: self.source(p, stage_name) for p in stage.takes}
            params = stage.resolve(self.upstream_params.get(stage_name, {}))
            log.info("%s: running it for its %s (not given)", stage_name, out_name)
            self.outputs[stage_name], self.reports[stage_name] = stage.function(inputs, params, self.progress)
        port_out = self.registry[stage_name].output(out_name)
        return KINDS[port_out.kind].as_stored(self.outputs[stage_name][out_name])


def _load(port, value):
    from meshprep.infra.guard import check_regular

    for v in (value if port.multiple else [value]):
        check_regular(v, port.cli or port.name)  # a FIFO would block the reader
    kind = KINDS[port.kind]
    if kind.load is None:
        raise InputError(f"{port.cli}: cannot be read from a file")
    if port.multiple and port.kind == "meshes":  # read when the stage asks (split: a group at a time)
        return artefacts.MeshFiles(value, label=f"reading {port.cli}")
    if port.multiple:
        return [kind.load(v) for v in value]
    return kind.load(value)


def _given(value):
    return value is not None and value != () and value != []


def check_outputs(stage, outputs, params):
    """Refuse, before any work, outputs that cannot be written: a wrong suffix, a folder
    where a file goes (or a file where a folder goes), a non-empty folder that meshprep did
    not write, without ``force`` (:func:`meshprep.infra.guard.check_replaceable`)."""
    from meshprep.infra.guard import check_replaceable

    force = params.get("force", False)
    for port in stage.writes:
        path = outputs.get(port.name)
        if not _given(path):
            continue
        kind = KINDS[port.kind]
        p = Path(path)
        if kind.folder:
            check_replaceable(p, force, what=port.cli, owner=stage.name)
        else:
            kind.check_output(p, port.cli)
            if p.is_dir():
                raise InputError(f"{p} is a folder; {port.cli} names a file")


def input_paths(stage, inputs, scene, params):
    """Every path the command reads, as (label, path, is_folder): the files and folders
    given for its inputs, the scene manifest and every file it names (upstream stages run
    here read them), and file-valued parameters (``metavar="FILE"``, e.g. ``--heads``)."""
    out = []
    for port in stage.takes:
        value = inputs.get(port.name)
        if not _given(value):
            continue
        for p in (value if port.multiple else [value]):
            out.append((port.cli or port.name, p, KINDS[port.kind].folder))
            if port.kind in MESH_KINDS:  # the files a mesh names: its MTL, atlases, buffers
                out += [(f"{port.cli or port.name}: the file {Path(p).name} names", f, False)
                        for f in companion_files(p)]
    if scene is not None:
        out.append(("the scene manifest", scene.path, False))
        for part in artefacts.SCENE_PARTS:
            out += [(f"the scene's {part}", f, False) for f in artefacts.scene_files(scene, part)]
    for p in stage.params:
        value = params.get(p.name)
        if p.metavar == "FILE" and isinstance(value, (str, Path)) and str(value) != "-":
            out.append((p.option, value, False))
    return out


def output_paths(stage, outputs):
    """Every path the command writes, as (label, path, is_folder): each output, and the
    files a mesh writer adds beside it (an OBJ's MTL; a textured mesh's atlases, by the glob
    of their names, :data:`~meshprep.infra.guard.PATTERN`)."""
    out = []
    for port in stage.writes:
        if not _given(outputs.get(port.name)):
            continue
        path, label = Path(outputs[port.name]), port.cli or port.name
        out.append((label, path, KINDS[port.kind].folder))
        if port.kind in MESH_KINDS:
            out += mesh_writes(label, path)
    return out


#: the kinds of port that are mesh files (read with the files they name, written with theirs)
MESH_KINDS = ("mesh", "mesh64", "meshes")


def mesh_writes(label, path):
    """The files a mesh writer may add beside ``path``: an OBJ's MTL and the atlases
    (:func:`~meshprep.formats.meshio.atlas_names`: ``<stem>_atlas<k>.png`` or ``.jpg``)."""
    from meshprep.infra.guard import PATTERN

    path = Path(path)
    out = [(f"{label} (its atlases)", path.parent / f"{path.stem}_atlas*", PATTERN)]
    if path.suffix.lower() == ".obj":
        out.append((f"{label} (its MTL)", path.with_suffix(".mtl"), False))
    return out


def run_command(stage, inputs, outputs, params, upstream_params=None, registry=None, progress=None,
                extra_outputs=()):
    """Run ``stage`` as its command does.

    Parameters
    ----------
    inputs : {port name: path, or list of paths} — the files given for the stage's inputs
        (an input not given comes from its upstream)
    outputs : {port name: path} — where to write the stage's outputs (an output not given is
        not written)
    params : {name: value} — the stage's parameters as given (the rest take their default)
    upstream_params : {stage name: {name: value}} — parameters of upstream stages this
        command runs itself (the record's ``expose``)
    extra_outputs : (label, path) pairs the caller writes itself (``--report``): checked,
        like every output, against every input before any work

    Returns the report, with ``upstream`` holding the reports of the stages run for inputs
    that were not given, and the paths written.
    """
    registry = registry or _registry()
    progress = progress or Silent()
    if stage.precheck is not None:
        stage.precheck()
    params = stage.resolve({k: v for k, v in params.items() if v is not None})
    from meshprep.core.rays import pin_library_threads

    pin_library_threads(params.get("threads"))
    scene_port = next((p for p in stage.takes if p.kind == "scene"), None)
    scene = None
    if scene_port is not None and _given(inputs.get(scene_port.name)):
        scene = _load(scene_port, inputs[scene_port.name])
    from meshprep.infra.guard import check_overlap

    check_overlap(output_paths(stage, outputs) + [(label, p, False) for label, p in extra_outputs if p],
                  input_paths(stage, inputs, scene, params))
    check_outputs(stage, outputs, params)
    resolver = Resolver(registry, scene, upstream_params, progress)
    values = {}
    for port in stage.takes:
        if port is scene_port:
            values[port.name] = scene
        elif _given(inputs.get(port.name)):
            values[port.name] = _load(port, inputs[port.name])
            if port.upstream:
                resolver.known[port.upstream] = values[port.name]
    for port in stage.takes:
        if port is not scene_port and not _given(inputs.get(port.name)):
            values[port.name] = resolver.source(port, stage.name)
    from meshprep.infra.memory import PeakMemory

    log.info("%s: running with %s", stage.name, ", ".join(f"{k}={v}" for k, v in params.items()))
    with PeakMemory() as peak:
        made, report = stage.function(values, params, progress)
    report["peak_memory_mb"] = peak.mb
    written = {}
    for port in stage.writes:
        path = outputs.get(port.name)
        if _given(path) and made.get(port.name) is not None:
            artefacts.save(port.kind, made[port.name], path, force=params.get("force", False), owner=stage.name)
            written[port.name] = str(path)
    if written:
        report["output"] = next(iter(written.values()))
        report["written"] = written
    if resolver.reports:
        report["upstream"] = resolver.reports
    return report


def _registry():
    from meshprep.pipelines.stages import REGISTRY

    return REGISTRY


def run_files(name, inputs=None, outputs=None, progress=None, **params):
    """Stage ``name`` run from Python as its command runs it: ``inputs`` and ``outputs`` map
    the record's port names to paths, ``params`` are the stage's (and, as ``<stage>__<name>``,
    an upstream stage's the command exposes). Returns the report.

    >>> run_files("sky", {"scene": "scene.toml"}, {"lapse": "lapse.json"}, order=2)  # doctest: +SKIP
    """
    registry = _registry()
    own, upstream = {}, {}
    for key, value in params.items():
        if "__" in key:
            stage, pname = key.split("__", 1)
            upstream.setdefault(stage, {})[pname] = value
        else:
            own[key] = value
    return run_command(registry[name], inputs or {}, outputs or {}, own, upstream, registry, progress)


def synth(outdir, scale="small", seed=0, date=None, minutes=None, force=False, progress=None, textures=False,
          texel_mm=None):
    """Write the synthetic scene to ``outdir`` (the ``synth`` stage and its writer); returns
    the stage's report."""
    stage = _registry()["synth"]
    params = stage.resolve({"scale": scale, "seed": seed, "date": date, "minutes": minutes, "force": force,
                            "textures": textures, "texel_mm": texel_mm})
    out = Path(outdir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        if not force:
            raise InputError(f"{out} exists and is not empty (pass --force to replace it)")
        from meshprep.infra.guard import check_replaceable

        check_replaceable(out, True, what="OUTDIR", owner="synth")  # never another command's folder
    outputs, report = stage.function({}, params, progress or Silent())
    artefacts.save("folder", outputs["scene"], out, force=True, owner="synth")
    report["output"] = str(outdir)
    return report
