"""The house rules, checked on the source: no entry point imports another, the low-level modules
never import Hydra, OmegaConf or the config helpers, and the repository cites no file it lacks."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "hjvin"
ENTRY_POINTS = ("train", "evaluate", "data", "bench", "bench_gppn", "bench_vi", "tables", "figures")
LOW_LEVEL = ("gridworld", "experts", "datasets", "mazes", "modules", "vi_loop", "gppn", "rollout",
             "shield", "limit",
             "evaluation", "oracle",
             "errors")
FORBIDDEN_LOW = ("hydra", "omegaconf", "hjvin.config", "lightning")


def imports(module: str) -> set[str]:
    """Every module ``module`` imports, at any depth of its code (lazy imports included)."""
    tree = ast.parse((PACKAGE / f"{module}.py").read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
            if node.module == "hjvin":  # from hjvin import records
                found |= {f"hjvin.{alias.name}" for alias in node.names}
    return found


@pytest.mark.parametrize("module", ENTRY_POINTS)
def test_no_entry_point_imports_another(module):
    others = {f"hjvin.{m}" for m in ENTRY_POINTS if m != module}
    assert not imports(module) & others


@pytest.mark.parametrize("module", LOW_LEVEL)
def test_low_level_modules_import_no_config_machinery(module):
    bad = {m for m in imports(module) for f in FORBIDDEN_LOW if m == f or m.startswith(f + ".")}
    assert not bad


def test_no_reference_to_files_outside_the_repository():
    cited = re.compile(r"METHOD\.md|shared/")
    files = [p for p in ROOT.rglob("*") if p.is_file() and p.suffix in (".py", ".md", ".yaml")
             and not {".venv", ".git", "outputs", "build"} & set(p.relative_to(ROOT).parts)
             and not p.name.endswith(".egg-info")]
    hits = [f"{p.relative_to(ROOT)}" for p in files
            if p != Path(__file__).resolve() and cited.search(p.read_text(errors="ignore"))]
    assert not hits


def test_docs_anchors_cited_in_the_code_exist():
    doc = (ROOT / "docs" / "method.md").read_text()
    anchors = set(re.findall(r'<a id="([a-z0-9-]+)"></a>', doc))
    anchors |= {re.sub(r"[^a-z0-9 -]", "", h.lower()).strip().replace(" ", "-")
                for h in re.findall(r"^#+ (.+)$", doc, flags=re.M)}
    cited = set()
    for p in [*PACKAGE.glob("*.py"), *(ROOT / "conf").rglob("*.yaml"), ROOT / "README.md"]:
        cited |= set(re.findall(r"docs/method\.md#([a-z0-9-]+)", p.read_text()))
    assert cited and cited <= anchors, cited - anchors


def _anchors(path: Path) -> set[str]:
    """The anchors of a Markdown file: explicit <a id="..."> tags and GitHub's heading slugs."""
    text = path.read_text()
    found = set(re.findall(r'<a id="([^"]+)"></a>', text))
    for heading in re.findall(r"^#+ (.+)$", text, flags=re.M):
        found.add(re.sub(r"[^a-z0-9 _-]", "", heading.lower()).strip().replace(" ", "-"))
    return found


def test_every_link_in_the_docs_resolves():
    """README.md and every page under docs/: each relative link names a file that exists, and
    each #anchor one that file has."""
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    broken = []
    for page in pages:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            if re.match(r"[a-z]+://", target) or target.startswith("mailto:"):
                continue
            file, _, anchor = target.partition("#")
            where = (page.parent / file).resolve() if file else page
            if not where.exists():
                broken.append(f"{page.relative_to(ROOT)}: {target} (no such file)")
            elif anchor and where.suffix == ".md" and anchor not in _anchors(where):
                broken.append(f"{page.relative_to(ROOT)}: {target} (no such anchor)")
    assert not broken, "\n".join(broken)
