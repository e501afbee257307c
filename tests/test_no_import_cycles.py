"""Issue 26: no import circle between the project's files, function-local imports included
(import-linter's contracts hold the layers; this holds every module against every other)."""

from __future__ import annotations

import sys

import grimp

PACKAGES = ("calibration", "config", "storage", "fleet", "pipelines", "services", "reports", "vehicle")


def import_cycles(graph) -> list[list[str]]:
    """The project's strongly connected sets of more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(module: str) -> None:
        index[module] = low[module] = len(index)
        stack.append(module)
        on_stack.add(module)
        for imported in graph.find_modules_directly_imported_by(module):
            if imported.split(".")[0] not in PACKAGES:
                continue
            if imported not in index:
                visit(imported)
                low[module] = min(low[module], low[imported])
            elif imported in on_stack:
                low[module] = min(low[module], index[imported])
        if low[module] == index[module]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == module:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10_000))
    try:
        for module in sorted(graph.modules):
            if module.split(".")[0] in PACKAGES and module not in index:
                visit(module)
    finally:
        sys.setrecursionlimit(limit)
    return found


def test_the_finder_finds_a_circle():
    graph = grimp.ImportGraph()
    for module in ("storage.a", "storage.b", "storage.c"):
        graph.add_module(module)
    graph.add_import(importer="storage.a", imported="storage.b")
    graph.add_import(importer="storage.b", imported="storage.a")
    graph.add_import(importer="storage.b", imported="storage.c")
    assert import_cycles(graph) == [["storage.a", "storage.b"]]


def test_no_module_of_the_project_imports_itself_through_others():
    assert import_cycles(grimp.build_graph(*PACKAGES)) == []
