"""Import arrows of the layout: the harness reaches models only through the registry, and modules that build on
each other do not import each other back (counting imports inside functions too)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _imports() -> dict[str, set[str]]:
    """Module -> the project modules it imports anywhere in its file (top level or inside functions)."""
    files = {}
    for pkg in ("harness", "metrics", "reports", "adapters"):
        for path in (ROOT / pkg).rglob("*.py"):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
            files[name] = path

    def known(target: str) -> str:
        while target and target not in files:
            target = target.rpartition(".")[0]
        return target

    graph = {}
    for name, path in files.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                deps |= {known(a.name) for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                deps |= {known(f"{node.module}.{a.name}") for a in node.names}
        graph[name] = deps - {name, ""}
    return graph


def _reaches(graph: dict[str, set[str]], start: str, goal: str) -> bool:
    seen, todo = set(), [start]
    while todo:
        m = todo.pop()
        if m == goal:
            return True
        if m not in seen:
            seen.add(m)
            todo += graph.get(m, ())
    return False


def test_the_harness_reaches_world_models_through_the_registry():
    graph = _imports()
    offenders = {m: sorted(d for d in deps if d.startswith("adapters"))
                 for m, deps in graph.items() if m.startswith("harness")}
    offenders = {m: d for m, d in offenders.items() if d}
    assert not offenders, f"harness modules importing adapters directly: {offenders}"


def test_no_import_cycles_between_platforms_policies_suites_and_results():
    graph = _imports()
    scope = [m for m in graph if m.startswith(("harness.envs", "harness.policies", "harness.suites"))
             or m == "harness.results"]
    # a package's __init__ re-exporting its modules is not an arrow back into it
    sub = {m: {d for d in graph[m] if d in scope and not m.startswith(d + ".")} for m in scope}
    cycles = sorted((a, b) for a in scope for b in sub[a] if _reaches(sub, b, a))
    assert not cycles, f"modules that import each other (directly or through others): {cycles}"
    assert not _reaches(graph, "harness.policies.maniskill_expert", "harness.envs.maniskill_backend")
    assert not _reaches(graph, "harness.policies.maniskill_bimanual_expert", "harness.envs.maniskill_backend")


def _reports_imports(path: Path) -> list[str]:
    """``file:line: module`` of every ``import reports[.x]`` and ``from reports[.x] import ...`` in ``path``."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            modules = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            modules = [node.module]
        else:
            continue
        found += [f"{path.relative_to(ROOT).as_posix()}:{node.lineno}: {m}" for m in modules
                  if m == "reports" or m.startswith("reports.")]
    return found


def test_only_the_command_layer_imports_reports():
    """``reports`` builds on ``harness``, so no harness module imports it back (inside functions neither): the
    runners return the run directory and write the videos, and the command (harness/cli.py) builds the report."""
    found = {path: _reports_imports(path) for path in sorted((ROOT / "harness").rglob("*.py"))}
    assert len(found) > 50 and ROOT / "harness" / "runner.py" in found
    cli = ROOT / "harness" / "cli.py"
    assert any(line.endswith(": reports") for line in found[cli]), f"the scan missed cli.py's imports: {found[cli]}"
    offenders = [line for path, lines in found.items() if path != cli for line in lines]
    assert not offenders, f"harness modules importing reports (only harness/cli.py may): {offenders}"


def test_metrics_stands_alone_as_a_library():
    """``metrics`` is usable without the harness: none of its modules imports harness, adapters or reports."""
    graph = _imports()
    offenders = {m: sorted(d for d in deps if d.split(".")[0] in ("harness", "adapters", "reports"))
                 for m, deps in graph.items() if m.split(".")[0] == "metrics"}
    offenders = {m: d for m, d in offenders.items() if d}
    assert not offenders, f"metrics modules importing the rest of the project: {offenders}"


def test_metrics_and_harness_agree_on_the_cache_root(monkeypatch, tmp_path):
    """The LPIPS trunk's cache and the harness's are one folder (metrics cannot import harness.paths)."""
    from harness.paths import default_cache
    from metrics.lpips_trunk import TRUNK_DIR_ENV, default_cache_root, trunk_dir

    monkeypatch.delenv(TRUNK_DIR_ENV, raising=False)
    for value in (None, str(tmp_path)):
        if value is None:
            monkeypatch.delenv("HARNESS_CACHE", raising=False)
        else:
            monkeypatch.setenv("HARNESS_CACHE", value)
        assert default_cache_root() == default_cache() and trunk_dir() == default_cache() / "lpips"
