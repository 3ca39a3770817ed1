"""The layers point one way and the modules form no cycle.

From the top down: the command line (``cli``, ``__main__``), the pipelines (registry, stages,
run), the stage packages, the formats, the shared core, the infrastructure. Nothing imports a
layer above its own; a stage imports only the stages before it in the pipeline (split → lod →
cull → buffers → sky → bake → runtime, then the synthetic scene, which draws its skies with
sky's model); no stage, format or core module imports Dask or the cluster module; and no module
imports itself back through others. A function's lazy import counts as much as a top-level one.

Run as a script, it prints what each module imports from the project and any violation:

    python tests/test_layers.py
"""

import ast
import importlib.metadata
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "meshprep"

#: the stage packages in pipeline order; a stage may import only those before it
STAGES = ("split", "lod", "cull", "buffers", "sky", "bake", "runtime", "synthetic")

#: the layers from the top down: (name, module prefixes); a module's layer is the first that names it
LAYERS = [("cli", ("meshprep.cli", "meshprep.__main__")),
          ("pipelines", ("meshprep.pipelines",)),
          ("stages", tuple(f"meshprep.{s}" for s in STAGES)),
          ("formats", ("meshprep.formats",)),
          ("core", ("meshprep.core",)),
          ("infra", ("meshprep.infra", "meshprep"))]

#: what only the infrastructure's cluster module and the layers above the stages may import
SCHEDULER = ("distributed", "dask", "meshprep.infra.cluster")


def _named(name, prefixes):
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def layer_of(name):
    for k, (_, prefixes) in enumerate(LAYERS):
        if _named(name, prefixes):
            return k
    return None


def stage_of(name):
    for k, stage in enumerate(STAGES):
        if _named(name, (f"meshprep.{stage}",)):
            return k
    return None


def module_name(path, root=ROOT):
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def modules(root=ROOT, planted=None):
    """{module name: path} of every module of the package under ``root``, with the
    ``planted`` ones (path relative to the package -> source) added."""
    found = {module_name(p, root): p for p in sorted((root / "meshprep").rglob("*.py"))}
    for rel in planted or {}:
        path = root / "meshprep" / rel
        found[module_name(path, root)] = path
    return found


def imports(path, root=ROOT, known=None, planted=None):
    """The modules ``path`` imports (absolute names), the project's and others' top-level
    packages, wherever in the file. ``from package import module`` imports the module (not the
    package's own code, which Python runs anyway but which then names nothing of its own).
    ``planted``: sources that stand for files (path relative to the package -> source)."""
    known = modules(root, planted) if known is None else known
    name = module_name(path, root)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    rel = path.relative_to(root / "meshprep").as_posix()
    text = (planted or {}).get(rel)
    out = set()
    for node in ast.walk(ast.parse(path.read_text() if text is None else text)):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            subs = {f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in known}
            out |= subs
            if len(subs) < len(node.names):  # names the module itself defines
                out.add(target)
    return out


def graph(root=ROOT, planted=None):
    """{module: the project modules it imports}, and {module: every name it imports}."""
    known = modules(root, planted)
    every = {name: imports(path, root, known, planted) for name, path in known.items()}
    project = {name: {t for t in deps if t in known and t != name} for name, deps in every.items()}
    return project, every


def violations(root=ROOT, planted=None):
    """Every broken rule, as (rule, module, imported module) triples; ``planted``: sources
    (path relative to the package -> text) checked as if they were files of it."""
    project, every = graph(root, planted)
    bad = []
    for name, deps in project.items():
        mine, my_stage = layer_of(name), stage_of(name)
        for target in sorted(deps):
            theirs, their_stage = layer_of(target), stage_of(target)
            if theirs is not None and theirs < mine:
                bad.append(("imports a layer above its own", name, target))
            elif my_stage is not None and their_stage is not None and their_stage > my_stage:
                bad.append(("imports a later stage", name, target))
    for name, deps in every.items():
        if layer_of(name) >= layer_of("meshprep.split") and name != "meshprep.infra.cluster":
            for target in sorted(deps):
                if _named(target, SCHEDULER):
                    bad.append(("imports the scheduler", name, target))
    bad += [("is part of an import cycle", *pair) for pair in cycles(project)]
    return bad


def cycles(project):
    """(module, imported module) edges that lie on a cycle: the edges inside each strongly
    connected component of more than one module (Tarjan's algorithm)."""
    index, low, on, stack, comps = {}, {}, set(), [], []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in project.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(comp)

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10_000))
    try:
        for v in sorted(project):
            if v not in index:
                visit(v)
    finally:
        sys.setrecursionlimit(limit)
    return sorted((v, w) for comp in comps for v in comp for w in project[v] if w in comp)


def test_the_package_keeps_every_rule():
    assert violations() == []


def test_every_module_has_a_layer_and_every_stage_package_exists():
    names = modules()
    assert all(layer_of(n) is not None for n in names)
    for stage in STAGES:
        assert f"meshprep.{stage}" in names, stage
    # the pipeline shows in the folder listing: a package per stage
    listing = {p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").is_file()}
    assert set(STAGES) | {"pipelines", "formats", "core", "infra"} <= listing, listing


PLANTED = {
    "core imports a stage": ("core/_probe.py", "from meshprep.lod import bands\n",
                             ("imports a layer above its own", "meshprep.core._probe", "meshprep.lod.bands")),
    "formats import the pipelines": ("formats/_probe.py", "def f():\n    from meshprep.pipelines import run\n",
                                     ("imports a layer above its own", "meshprep.formats._probe",
                                      "meshprep.pipelines.run")),
    "a stage imports the pipelines": ("bake/_probe.py", "from ..pipelines.artefacts import KINDS\n",
                                      ("imports a layer above its own", "meshprep.bake._probe",
                                       "meshprep.pipelines.artefacts")),
    "a stage imports the command line": ("cull/_probe.py", "import meshprep.cli\n",
                                         ("imports a layer above its own", "meshprep.cull._probe", "meshprep.cli")),
    "a stage imports a later stage": ("sky/_probe.py", "from meshprep.bake.shadows import shadow_bits\n",
                                      ("imports a later stage", "meshprep.sky._probe", "meshprep.bake.shadows")),
    "a stage imports Dask": ("lod/_probe.py", "def f():\n    from distributed import get_worker\n",
                             ("imports the scheduler", "meshprep.lod._probe", "distributed")),
    "a stage imports the cluster module": ("cull/_probe.py", "from meshprep.infra import cluster\n",
                                           ("imports the scheduler", "meshprep.cull._probe",
                                            "meshprep.infra.cluster")),
    "core imports the cluster module": ("core/_probe.py", "from meshprep.infra.cluster import Cluster\n",
                                        ("imports the scheduler", "meshprep.core._probe", "meshprep.infra.cluster")),
}


@pytest.mark.parametrize("case", sorted(PLANTED))
def test_a_planted_violation_is_found(case):
    # planted in memory, as if a file of the package: the checkout is never written
    where, text, found = PLANTED[case]
    assert found in violations(planted={where: text})


def test_a_planted_cycle_is_found():
    # infra's errors importing the atomic writes, which import the errors: a cycle inside one layer
    errors = (PACKAGE / "infra" / "errors.py").read_text()
    bad = violations(planted={"infra/errors.py": errors + "\n\ndef _probe():\n    from meshprep.infra import atomic\n"})
    assert ("is part of an import cycle", "meshprep.infra.errors", "meshprep.infra.atomic") in bad
    assert ("is part of an import cycle", "meshprep.infra.atomic", "meshprep.infra.errors") in bad


def test_the_installed_distribution_holds_only_meshprep():
    dists = importlib.metadata.packages_distributions()
    tops = {top for top, names in dists.items() if "meshprep" in names}
    assert tops == {"meshprep"}, tops


def test_a_built_wheel_puts_only_meshprep_in_site_packages(tmp_path):
    # build from a copy of the sources, so the build leaves nothing in the checkout
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(PACKAGE, src / "meshprep", ignore=shutil.ignore_patterns("__pycache__"))
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(src)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    wheel = next(tmp_path.glob("meshprep-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"meshprep"}, tops
    for sub in ("meshprep/sky/sh.py", "meshprep/pipelines/stages.py", "meshprep/synthetic/temple.py",
                "meshprep/cull/sampler.py", "meshprep/lod/stream.py", "meshprep/runtime/web/viewer.js",
                "meshprep/runtime/web/index.html", "meshprep/infra/executors.py"):
        assert sub in names, sub


if __name__ == "__main__":
    project, _ = graph()
    for name in sorted(project):
        print(f"{LAYERS[layer_of(name)][0]:>10}  {name}: {', '.join(sorted(project[name])) or '-'}")
    bad = violations()
    for rule, a, b in bad:
        print(f"{a} {rule}: {b}")
    print(f"{len(bad)} violation(s)")
    sys.exit(1 if bad else 0)
