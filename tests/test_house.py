"""The house rules, checked on the source: the package's rooms sit on floors and import only
downwards, no module cycle, no two modules whose names differ by a suffix, no entry point imports
another, the low-level rooms never import Hydra, OmegaConf or the config helpers, and the
repository cites no file it lacks."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "hjvin"
# A room is a sub-package, or a top-level module. Each room may import its own floor's rooms only
# where named here, and any room on a lower floor: the architecture, read bottom to top.
FLOORS = {
    "core": 1, "worlds": 1,                   # errors and atomic writes; rules, maps, experts
    "data": 2, "filters": 2,                  # splits, cache, file format; the safety filters
    "planners": 3,                            # VIN, HJ-VIN, GPPN
    "metrics": 4,                             # rollouts, the metric schema, the exact oracles
    "config": 5, "reporting": 5,              # config checks; run records, reading them
    "imitation": 6,                           # LightningModule, DataModule, transfer
    "train": 7, "evaluate": 7, "tables": 7, "figures": 7, "stage2_probe": 7, "bench": 7,
    "route": 7, "pretrained": 7, "draw": 7,
}
ENTRY_POINTS = ("train", "evaluate", "tables", "figures", "stage2_probe", "bench", "draw",
                "route", "pretrained")
LOW_LEVEL = ("core", "worlds", "data", "filters", "planners", "metrics")
CONFIG_AWARE = ("planners.registry",)  # builds a planner from its config node (hydra's instantiate)
FORBIDDEN_LOW = ("hydra", "omegaconf", "hjvin.config", "lightning")
MAX_FLOORS = 7


def modules() -> dict[str, Path]:
    """Every module of the package by dotted name below ``hjvin`` (``metrics.rollout``)."""
    found = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        if parts[-1] != "__init__":
            found[".".join(parts)] = path
    return found


def room(module: str) -> str:
    """The room of a module: its first name (``metrics`` for ``metrics.rollout``)."""
    return module.split(".")[0]


def imports(module: str) -> set[str]:
    """Every module ``module`` imports, at any depth of its code (lazy imports included)."""
    tree = ast.parse(modules()[module].read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
            if node.module.startswith("hjvin"):  # from hjvin.data import cache
                found |= {f"{node.module}.{alias.name}" for alias in node.names}
    return found


def own_imports(module: str) -> set[str]:
    """The package's modules that ``module`` imports (names below ``hjvin``)."""
    known = modules()
    return {m.removeprefix("hjvin.") for m in imports(module)
            if m.startswith("hjvin.") and m.removeprefix("hjvin.") in known}


def test_every_room_has_a_floor():
    assert {room(m) for m in modules()} <= set(FLOORS), {room(m) for m in modules()} - set(FLOORS)
    assert max(FLOORS.values()) <= MAX_FLOORS


def test_rooms_import_only_downwards():
    """A room imports its own modules and the rooms on lower floors, never one beside or above."""
    bad = []
    for module in modules():
        here = room(module)
        for other in own_imports(module):
            there = room(other)
            if there != here and FLOORS[there] >= FLOORS[here]:
                bad.append(f"{module} (floor {FLOORS[here]}) imports {other} (floor {FLOORS[there]})")
    assert not bad, "\n".join(bad)


def test_no_import_cycle():
    graph = {m: own_imports(m) for m in modules()}
    state: dict[str, int] = {}

    def visit(node, path):
        state[node] = 1
        for nxt in graph[node]:
            if state.get(nxt) == 1:
                raise AssertionError(" -> ".join([*path, node, nxt]))
            if nxt not in state:
                visit(nxt, [*path, node])
        state[node] = 2

    for m in graph:
        if m not in state:
            visit(m, [])


def test_no_two_module_names_differ_by_a_suffix():
    """evaluate/evaluation, data/datasets/datamodule: one name a prefix of another reads as the
    same thing twice. Packages count as names too."""
    names = {p.split(".")[-1] for p in modules()} | {d.name for d in PACKAGE.iterdir() if d.is_dir()
                                                     and (d / "__init__.py").exists()}
    names -= {"__main__", "__pycache__"}
    clash = sorted((a, b) for a in names for b in names if a != b and b.startswith(a))
    assert not clash


def entry_point(module: str) -> str | None:
    """The entry point a module belongs to (``bench`` for ``bench.step_vi``), or None."""
    return module.split(".")[0] if module.split(".")[0] in ENTRY_POINTS else None


@pytest.mark.parametrize("module", [m for m in modules() if entry_point(m)])
def test_no_entry_point_imports_another(module):
    mine = entry_point(module)
    assert not {entry_point(m) for m in own_imports(module)} - {None, mine}


@pytest.mark.parametrize("module", [m for m in modules() if room(m) in LOW_LEVEL
                                    and m not in CONFIG_AWARE])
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


def test_every_number_the_readmes_results_quote_is_on_a_page_they_cite():
    """README's Results section: each decimal it quotes (99.72, 0.03, ...) is written on one of
    the docs pages that section links, so that a number the README states has a page behind it
    with its command and commit, and a page that changes cannot leave the README behind."""
    readme = (ROOT / "README.md").read_text()
    section = readme.split("\n## Results\n", 1)[1].split("\n## ", 1)[0]
    cited = {ROOT / link for link in re.findall(r"\]\((docs/[^)#\s]+\.md)", section)}
    assert cited, "the Results section links no page"
    pages = "\n".join(page.read_text() for page in cited)
    on_pages = set(re.findall(r"(?<![\d.])\d+\.\d+(?![\d.])", pages))
    quoted = set(re.findall(r"(?<![\d.\w])\d+\.\d+(?![\d.])", section))
    missing = sorted(quoted - on_pages, key=float)
    assert not missing, f"README Results quote {missing}, found on none of {sorted(p.name for p in cited)}"


def test_the_readme_layout_names_every_module():
    """README's Layout names each module (bench/ as one: its benchmarks), so that it cannot
    fall behind the code."""
    readme = (ROOT / "README.md").read_text()
    layout = readme[readme.index("## Layout"):readme.index("## Citing")]
    missing = sorted(m for m, path in modules().items() if not m.startswith("bench.")
                     and path.name != "__main__.py" and path.name not in layout)
    assert not missing, f"README's Layout does not name {missing}"


def test_the_tests_mirror_the_package():
    """tests/<room>/ holds the tests of hjvin/<room>/ (tests/planners/ for hjvin/planners/); the
    tests of the top-level modules (the entry points) and of the repository as a whole sit in
    tests/ itself."""
    tests = ROOT / "tests"
    folders = {p.name for p in tests.iterdir() if p.is_dir() and any(p.glob("test_*.py"))}
    rooms = {d.name for d in PACKAGE.iterdir() if (d / "__init__.py").exists()}
    assert folders <= rooms, folders - rooms
    nested = [str(p.relative_to(tests)) for p in tests.glob("*/*/test_*.py")]
    assert not nested, nested

