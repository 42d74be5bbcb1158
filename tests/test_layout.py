"""The package layout is the pipeline's: floors that import one way, deps that cover imports.

`core` imports nothing else of the project; `planner` imports `core`; a stage package imports
`core`, `planner` and itself, never another stage; nothing imports in a circle; and every file a
stage's entry point imports (transitively, inside the project) is covered by that stage's `deps`
in `dvc.yaml`, whose `params` are exactly the keys the stage reads (`PARAMS`).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import yaml

from pipeline.cli import STAGES
from tests.helpers.repo import ROOT

PACKAGE = ROOT / "pipeline"
FLOORS = {"core": {"core"}, "planner": {"core", "planner"}}


def module_of(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def file_of(module: str) -> Path | None:
    base = ROOT / Path(*module.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def project_imports(path: Path) -> set[str]:
    """Modules of the project that `path` imports (any nesting, TYPE_CHECKING included)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            # `from pipeline.x import y`: y may be a module or a name in pipeline.x
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            if name.split(".")[0] == "pipeline" and file_of(name) is not None:
                found.add(name)
    return found


def import_graph() -> dict[str, set[str]]:
    graph = {}
    for path in PACKAGE.rglob("*.py"):
        graph[module_of(path)] = project_imports(path) - {module_of(path)}
    return graph


def closure(module: str, graph: dict[str, set[str]]) -> set[str]:
    seen, todo = set(), [module]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        parts = m.split(".")
        # importing pipeline.a.b runs pipeline/__init__ and pipeline/a/__init__ too
        todo.extend(".".join(parts[:i]) for i in range(1, len(parts)))
        todo.extend(graph.get(m, ()))
    return seen


def covered(path: Path, deps: list[str]) -> bool:
    rel = path.relative_to(ROOT).as_posix()
    return any(rel == d or rel.startswith(d.rstrip("/") + "/") for d in deps)


def stage_deps() -> dict[str, dict]:
    return yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]


def floor(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or (len(parts) == 2 and parts[1] in FLOORS) else None


def layering_violations(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for module, imports in graph.items():
        own = floor(module)
        if own is None or module in ("pipeline.cli", "pipeline.__main__"):
            continue
        allowed = FLOORS.get(own, {"core", "planner", own})
        for imp in imports:
            target = floor(imp)
            if target is None and imp in ("pipeline.cli", "pipeline.__main__"):
                bad.append(f"{module} imports the CLI {imp}")
            elif target is not None and target not in allowed:
                bad.append(f"{module} ({own}) imports {imp} ({target})")
    return sorted(bad)


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    found, state = [], {}

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for n in graph.get(m, ()):
            if state.get(n) == 1:
                found.append(stack[stack.index(n):] + [n] if n in stack else [m, n])
            elif n not in state:
                visit(n, [*stack, n])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    return found


def test_every_stage_folder_has_params_stage_and_errors() -> None:
    for stage in STAGES:
        for name in ("__init__.py", "params.py", "stage.py", "errors.py"):
            assert (PACKAGE / stage / name).is_file(), f"pipeline/{stage}/{name} missing"


@pytest.mark.parametrize("stage", STAGES)
def test_dvc_deps_cover_every_imported_file(stage: str) -> None:
    graph = import_graph()
    deps = stage_deps()[stage]["deps"]
    needed = closure(f"pipeline.{stage}.stage", graph) | closure("pipeline.cli", graph)
    needed |= closure("pipeline.__main__", graph)
    missing = sorted(str(file_of(m).relative_to(ROOT)) for m in needed
                     if file_of(m) is not None and not covered(file_of(m), deps))
    assert not missing, f"dvc.yaml: stage {stage} imports files its deps do not cover: {missing}"


@pytest.mark.parametrize("stage", STAGES)
def test_dvc_params_are_the_keys_the_stage_reads(stage: str) -> None:
    import importlib

    declared = importlib.import_module(f"pipeline.{stage}.stage").PARAMS
    assert list(stage_deps()[stage]["params"]) == list(declared)


def test_imports_run_down_the_floors_only() -> None:
    assert layering_violations(import_graph()) == []


def test_no_import_cycles() -> None:
    assert cycles(import_graph()) == []


def test_the_checks_catch_a_stage_importing_another_stage() -> None:
    graph = import_graph()
    graph["pipeline.fit.stage"] = graph["pipeline.fit.stage"] | {"pipeline.train.networks"}
    assert layering_violations(graph) == [
        "pipeline.fit.stage (fit) imports pipeline.train.networks (train)"]
    graph["pipeline.core.dmp"] = graph["pipeline.core.dmp"] | {"pipeline.core.tasks"}
    graph["pipeline.core.tasks"] = graph["pipeline.core.tasks"] | {"pipeline.core.dmp"}
    assert cycles(graph)


def test_every_package_has_a_public_face() -> None:
    for init in PACKAGE.rglob("__init__.py"):
        tree = ast.parse(init.read_text())
        assert ast.get_docstring(tree), f"{init}: no docstring"
        names = [t.id for n in tree.body if isinstance(n, ast.Assign) for t in n.targets
                 if isinstance(t, ast.Name)]
        assert "__all__" in names, f"{init}: no __all__"


def test_no_test_module_imports_another_test_module() -> None:
    tests = ROOT / "tests"
    for path in tests.rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                leaf = node.module.split(".")[-1]
                assert not leaf.startswith("test_") and leaf != "conftest", (
                    f"{path.relative_to(ROOT)} imports {node.module}")


def contract_modules(graph: dict[str, set[str]]) -> set[str]:
    """The planner contract that leaves the project: what a consumer's loader imports."""
    return {m for m in closure("pipeline.planner.artifact", graph) if floor(m) == "planner"}


def floor_placement_violations(graph: dict[str, set[str]]) -> list[str]:
    """Floor modules (core/, planner/) that only one stage, or none, uses.

    A module in a floor serves two stages or more (directly, or through the floor modules that
    import it), or only other floor modules (a building block of them), or belongs to the
    planner contract. A module that one stage alone uses belongs in that stage's package: the
    DVC deps are whole folders, so an edit to it in a floor would rerun stages that never call
    it. (The rule is per module: a module that a second stage uses for one function passes;
    such splits, like the time-scale calibration's, are found by reading.)
    """
    stages_of: dict[str, set[str]] = {}
    floor_users: dict[str, set[str]] = {}
    for module, imports in graph.items():
        own = floor(module)
        for imp in imports:
            if floor(imp) not in FLOORS or imp == module:
                continue
            if own in FLOORS:
                floor_users.setdefault(imp, set()).add(module)
            elif own is not None:
                stages_of.setdefault(imp, set()).add(own)
    contract = contract_modules(graph)

    def served(module: str, seen: frozenset = frozenset()) -> set[str]:
        """The stages that use `module`, directly or through the floor modules importing it."""
        out = set(stages_of.get(module, set()))
        for user in floor_users.get(module, set()) - seen:
            out |= served(user, seen | {module})
        return out

    bad = []
    for module in sorted(graph):
        if floor(module) not in FLOORS or module.split(".")[-1] in ("errors", "params") \
                or module in ("pipeline.core", "pipeline.planner") or module in contract:
            continue
        stages = served(module)
        if len(stages) == 1:
            bad.append(f"{module} is used by one stage only ({next(iter(stages))}): move it there")
        elif not stages and not floor_users.get(module):
            bad.append(f"{module} is used by no stage")
    return bad


def test_floor_modules_serve_two_stages_or_the_planner_contract() -> None:
    assert floor_placement_violations(import_graph()) == []


def test_the_placement_rule_catches_a_one_stage_module() -> None:
    graph = {m: set(i) for m, i in import_graph().items()}
    graph["pipeline.core.fit_only"] = set()
    graph["pipeline.fit.stage"] = graph["pipeline.fit.stage"] | {"pipeline.core.fit_only"}
    graph["pipeline.core.unused"] = set()
    assert floor_placement_violations(graph) == [
        "pipeline.core.fit_only is used by one stage only (fit): move it there",
        "pipeline.core.unused is used by no stage"]
