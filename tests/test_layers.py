"""The import graph: one-way layers and no cycles (static analysis with grimp).

Layers, each importing only those below it:

1. ``zerograsp_env`` without its evaluation layer: the cell, the env, the policy interface;
2. ``policy``: the policies, the network, its data and training;
3. ``zerograsp_env.evaluation`` (and the ``zerograsp_env.evaluate`` forwarder): evaluation.

Imports inside functions count too: grimp reads every import statement.
"""

from __future__ import annotations

import grimp
import networkx as nx
import pytest

EVALUATION = ("zerograsp_env.evaluation", "zerograsp_env.evaluate")


@pytest.fixture(scope="module")
def graph():
    return grimp.build_graph("zerograsp_env", "policy", include_external_packages=False)


def _in(module: str, packages) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


def _violations(graph, sources, forbidden) -> list[str]:
    found = []
    for importer in sorted(sources):
        for imported in sorted(graph.find_modules_directly_imported_by(importer)):
            if _in(imported, forbidden):
                found.append(f"{importer} -> {imported}")
    return found


def test_env_layer_imports_neither_policy_nor_evaluation(graph):
    env = {m for m in graph.modules if _in(m, ("zerograsp_env",)) and not _in(m, EVALUATION)}
    assert "zerograsp_env.pick_v0" in env and "zerograsp_env.policies" in env
    assert _violations(graph, env, ("policy", *EVALUATION)) == []


def test_policy_layer_does_not_import_evaluation(graph):
    policies = {m for m in graph.modules if _in(m, ("policy",))}
    assert "policy.zerograsp" in policies
    assert _violations(graph, policies, EVALUATION) == []


def test_no_import_cycles(graph):
    g = nx.DiGraph()
    for importer in graph.modules:
        for imported in graph.find_modules_directly_imported_by(importer):
            # A package importing its own submodules (``__init__`` re-exports) is not a cycle
            # unless a submodule imports the package back; both directions are edges here.
            g.add_edge(importer, imported)
    cycles = [c for c in nx.simple_cycles(g) if len(c) > 1]
    assert cycles == [], "import cycles: " + "; ".join(" -> ".join(c + [c[0]]) for c in cycles[:10])


def test_the_checks_see_a_violation():
    """The checker itself: a graph with an env module importing a policy module is caught."""
    g = grimp.ImportGraph()
    for m in ("zerograsp_env", "zerograsp_env.scene", "policy", "policy.geometric"):
        g.add_module(m)
    g.add_import(importer="zerograsp_env.scene", imported="policy.geometric")
    assert _violations(g, {"zerograsp_env.scene"}, ("policy",)) == ["zerograsp_env.scene -> policy.geometric"]
