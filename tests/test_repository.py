"""A clone of the repository is complete on its own: nothing reads from outside it, and every
document the code cites is in it."""

import pathlib
import re

from conftest import fixture_dir

ROOT = pathlib.Path(__file__).resolve().parents[1]
SOURCES = [p for d in ("src", "tests", "benchmarks", "scripts", "studies") for p in (ROOT / d).rglob("*.py")]
TEXTS = SOURCES + [ROOT / "README.md", ROOT / "Makefile", ROOT / ".ci" / "run", *(ROOT / "docs").glob("*.md"),
                   *(ROOT / "studies").glob("*.sh"), ROOT / "studies" / "README.md"]


def test_the_reference_trajectories_are_in_the_repository():
    for task, files in (("keepaway", 12), ("physical-deception", 6), ("predator-prey", 9)):
        folder = fixture_dir(task)
        assert ROOT in folder.parents
        assert len(list(folder.glob("*.npz"))) == files and (folder / "README.md").exists()


def test_nothing_reads_from_beside_the_repository():
    this = pathlib.Path(__file__).resolve()
    for path in TEXTS:
        if path.resolve() == this:
            continue
        text = path.read_text()
        for outside in ("../shared", "shared/fixtures", "SPEC.md", "parents[2]"):
            assert outside not in text, f"{path.relative_to(ROOT)} refers to {outside!r}, outside the repository"


def test_every_cited_document_exists():
    cited = {m for path in TEXTS for m in re.findall(r"\b((?:docs|tests/data/\w+)/[\w.-]+\.md)\b", path.read_text())}
    assert "docs/algorithm.md" in cited and "docs/environment.md" in cited
    missing = sorted(c for c in cited if not (ROOT / c).exists())
    assert not missing, f"cited but not in the repository: {missing}"


def _imports() -> dict[str, set[str]]:
    """Every riskmarl module and the riskmarl modules it imports (anywhere in it)."""
    import ast

    package = ROOT / "src" / "riskmarl"
    modules = {}
    for path in package.rglob("*.py"):
        parts = path.relative_to(package.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        modules[name] = path
    graph = {}
    for name, path in modules.items():
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("riskmarl"):
                found |= {f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module
                          for a in node.names}
            elif isinstance(node, ast.Import):
                found |= {a.name for a in node.names if a.name.startswith("riskmarl")}
        graph[name] = {m for m in found if m in modules and m != name}
    return graph


def test_the_layers_import_downwards_only():
    """envs know nothing of algorithms or experiments; algorithms nothing of experiments; no cycles."""
    graph = _imports()
    for name, deps in graph.items():
        if name.startswith("riskmarl.envs"):
            assert not {d for d in deps if d.startswith(("riskmarl.algos", "riskmarl.experiments"))}, name
        if name.startswith("riskmarl.algos"):
            assert not {d for d in deps if d.startswith("riskmarl.experiments")}, name

    def visit(node, path):
        assert node not in path, f"import cycle: {' -> '.join(path[path.index(node):] + [node])}"
        for dep in graph[node]:
            if not (dep == "riskmarl" or (node.startswith(dep + ".") and dep.count(".") < node.count("."))):
                visit(dep, path + [node])  # a package's __init__ importing its own modules is not a cycle

    for name in graph:
        visit(name, [])



def test_the_results_layout_is_below_what_reads_and_writes_results():
    """experiments.layout (every results file's name, reader and writer) reaches none of the modules
    that train, report or plot, so they all call down into it; the report is called from above
    only (reproduce, the command line); of the experiments only plots.py draws."""
    import ast

    graph = _imports()
    ex = "riskmarl.experiments."
    reached, todo = set(), [ex + "layout"]
    while todo:
        for dep in graph[todo.pop()] - reached:
            reached.add(dep)
            todo.append(dep)
    assert not reached & {ex + m for m in ("run", "reproduce", "report", "frontier", "tables", "plots")}, reached
    for name in ("report", "frontier", "tables", "plots"):
        assert not graph[ex + name] & {ex + "report", ex + "reproduce"}, name

    def imports_matplotlib(path) -> bool:
        names = [n.module or "" for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.ImportFrom)]
        names += [a.name for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Import) for a in n.names]
        return any(name.split(".")[0] == "matplotlib" for name in names)

    assert {p.stem for p in (ROOT / "src" / "riskmarl" / "experiments").glob("*.py") if imports_matplotlib(p)} == {"plots"}
