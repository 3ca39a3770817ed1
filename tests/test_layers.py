"""The layers point one way: the command line on top, the pipeline below it, the geometry,
shading and synthetic packages below that — nothing imports a layer above its own.

Run as a script, it prints what each layer imports from the project:

    python tests/test_layers.py
"""

import ast
import importlib.metadata
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "meshprep"

#: the layers from the top down; a module's layer is the first prefix that names it
LAYERS = [("cli", ("meshprep.cli", "meshprep.__main__")), ("pipelines", ("meshprep.pipelines",)),
          ("geometry, shading, synthetic", ("meshprep",))]


def module_name(path):
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def layer_of(name):
    for k, (_, prefixes) in enumerate(LAYERS):
        if any(name == p or name.startswith(p + ".") for p in prefixes):
            return k
    return None


def is_module(name):
    path = ROOT.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def project_imports(path):
    """The project modules ``path`` imports (absolute names), wherever in the file (a
    function's lazy import counts as much as a top-level one)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "meshprep"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "meshprep":
                continue
            out.add(target)
            # ``from meshprep import pipelines`` imports the sub-package, ``from . import sh`` a module
            out |= {f"{target}.{a.name}" for a in node.names if is_module(f"{target}.{a.name}")}
    return out


def upward_imports():
    """(module, imported module) pairs where a module imports a layer above its own."""
    bad = []
    for path in sorted(PACKAGE.rglob("*.py")):
        name = module_name(path)
        mine = layer_of(name)
        for target in sorted(project_imports(path)):
            theirs = layer_of(target)
            if theirs is not None and theirs < mine:
                bad.append((name, target))
    return bad


def test_no_module_imports_a_layer_above_its_own():
    assert upward_imports() == []


def test_the_layer_check_finds_an_upward_import(tmp_path, monkeypatch):
    # the check itself can fail: a shading module that imports the pipeline package
    fake = PACKAGE / "shading" / "_layer_probe.py"
    fake.write_text("def f():\n    from ..pipelines import run\n    return run\n")
    try:
        assert ("meshprep.shading._layer_probe", "meshprep.pipelines.run") in upward_imports()
    finally:
        fake.unlink()


def test_the_installed_distribution_holds_only_meshprep():
    dists = importlib.metadata.packages_distributions()
    tops = {top for top, names in dists.items() if "meshprep" in names}
    assert tops == {"meshprep"}, tops


def test_a_built_wheel_puts_only_meshprep_in_site_packages(tmp_path):
    import shutil

    # build from a copy of the sources, so the build leaves nothing in the checkout
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(PACKAGE, src / "meshprep", ignore=shutil.ignore_patterns("__pycache__"))
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(src)],
                       capture_output=True, text=True, timeout=600)
    if r.returncode != 0 and "Could not" in r.stderr:
        pytest.skip(f"cannot build a wheel here: {r.stderr.strip().splitlines()[-1]}")
    assert r.returncode == 0, r.stderr
    wheel = next(tmp_path.glob("meshprep-*.whl"))
    tops = {n.split("/")[0] for n in zipfile.ZipFile(wheel).namelist()}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"meshprep"}, tops
    names = zipfile.ZipFile(wheel).namelist()
    for sub in ("meshprep/shading/sh.py", "meshprep/pipelines/stages.py", "meshprep/synthetic/temple.py",
                "meshprep/cull/sampler.py"):
        assert sub in names, sub


if __name__ == "__main__":
    for path in sorted(PACKAGE.rglob("*.py")):
        name = module_name(path)
        deps = sorted({t for t in project_imports(path) if t != name})
        print(f"{LAYERS[layer_of(name)][0]:>30}  {name}: {', '.join(deps) or '-'}")
    bad = upward_imports()
    print("upward imports:", bad or "none")
    sys.exit(1 if bad else 0)
