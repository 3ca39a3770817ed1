"""The README and docs/ point at what exists: the README stays a page a newcomer reads, every
relative link resolves, and every source path or module the text names is there."""

import importlib
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

LINK = re.compile(r"\]\(([^)\s#]+)(?:#[^)]*)?\)")
PATH = re.compile(r"(?<![\w/.])((?:meshprep|tests|bench|tools)/[\w./-]*\w)(?![\w<*])")
MODULE = re.compile(r"(?<![\w.])(meshprep(?:\.[a-z_][a-z0-9_]*)+)")


def test_the_readme_is_short():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 300


def test_every_relative_link_resolves():
    broken = []
    for page in PAGES:
        for target in LINK.findall(page.read_text()):
            if "://" in target or target.startswith("mailto:"):
                continue
            if not (page.parent / target).exists():
                broken.append(f"{page.relative_to(ROOT)}: {target}")
    assert broken == []


def _module_exists(name):
    """``name`` is a module of the package, or an attribute (chain) of one."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):  # the longest prefix that is a module, the rest attributes
        base = ROOT.joinpath(*parts[:k])
        if base.with_suffix(".py").is_file() or (base / "__init__.py").is_file():
            obj = importlib.import_module(".".join(parts[:k]))
            for attr in parts[k:]:
                if not hasattr(obj, attr):
                    return False
                obj = getattr(obj, attr)
            return True
    return False


def test_every_named_source_path_and_module_exists():
    missing = []
    for page in PAGES:
        text = page.read_text()
        for path in PATH.findall(text):
            if "*" in path or "<" in path:
                continue
            if not (ROOT / path).exists():
                missing.append(f"{page.relative_to(ROOT)}: {path}")
        for name in MODULE.findall(text):
            if not _module_exists(name):
                missing.append(f"{page.relative_to(ROOT)}: {name}")
    assert missing == []
