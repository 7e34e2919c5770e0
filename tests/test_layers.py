"""The package layout holds: imports run one way (no loop, type-only imports included), no
module reaches into another module's private names, and only companion.assemble puts the
running service together (docs/architecture.md)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("companion", "sitl_stub")


def module_name(path: Path) -> str:
    """``companion/status/view.py`` -> ``companion.status.view`` (a package is its __init__)."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules(package: str) -> dict[str, Path]:
    """Every module of ``package`` by dotted name."""
    return {module_name(p): p for p in sorted((ROOT / package).rglob("*.py"))}


def _resolve(mod: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The absolute module a ``from`` import names (relative imports resolved)."""
    if node.level == 0:
        return node.module or ""
    base = mod.split(".")
    base = base if is_package else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, *([node.module] if node.module else [])])


def imports_of(mod: str, path: Path, known: set[str]) -> set[str]:
    """The project modules ``mod`` imports anywhere in its file: top level, inside functions
    and under ``if TYPE_CHECKING`` alike (``from pkg import sub`` counts as importing sub)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    out: set[str] = set()
    is_package = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(mod, is_package, node)
            # ``from pkg import sub`` imports the module sub; ``from mod import name`` mod.
            names = [f"{target}.{a.name}" if f"{target}.{a.name}" in known else target
                     for a in node.names]
        else:
            continue
        for name in names:
            # The deepest project module the name is, or is inside of.
            parts = name.split(".")
            for k in range(len(parts), 0, -1):
                cand = ".".join(parts[:k])
                if cand in known:
                    if cand != mod:
                        out.add(cand)
                    break
    return out


def graph(package: str) -> dict[str, set[str]]:
    """Import edges between the modules of ``package`` (and the other project packages)."""
    known = {m for p in PACKAGES for m in modules(p)}
    return {m: imports_of(m, p, known) for m, p in modules(package).items()}


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One import loop as a list of modules (first repeated at the end), or None."""
    white, grey, black = 0, 1, 2
    colour = dict.fromkeys(edges, white)
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        colour[m] = grey
        stack.append(m)
        for n in sorted(edges.get(m, ())):
            if n not in colour:
                continue
            if colour[n] == grey:
                return [*stack[stack.index(n):], n]
            if colour[n] == white:
                found = visit(n)
                if found:
                    return found
        stack.pop()
        colour[m] = black
        return None

    for m in sorted(edges):
        if colour[m] == white:
            found = visit(m)
            if found:
                return found
    return None


def test_a_loop_is_found() -> None:
    """The check can fail: a two-module loop and a three-module loop are both reported."""
    assert find_cycle({"a": {"b"}, "b": {"a"}}) == ["a", "b", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_type_only_and_function_imports_are_edges(tmp_path: Path) -> None:
    """``if TYPE_CHECKING`` and imports inside functions count: a loop through them is a loop."""
    src = ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from companion.daemon import X\n"
           "def f():\n    from companion import fleet\n")
    p = tmp_path / "m.py"
    p.write_text(src)
    got = imports_of("companion.m", p, {"companion.daemon", "companion.fleet", "companion"})
    assert got == {"companion.daemon", "companion.fleet"}


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_loop(package: str) -> None:
    edges = graph(package)
    assert len(edges) > 10
    assert find_cycle(edges) is None


def test_only_the_assembly_imports_every_service() -> None:
    """The core does not know the services around it; companion.assemble joins them."""
    edges = graph("companion")
    services = {"companion.status.service", "companion.status.view", "companion.status.metrics",
                "companion.mission.commands", "companion.assemble"}
    core = {"companion.daemon", "companion.fleet", "companion.planner", "companion.mavlink",
            "companion.transport", "companion.swarm.node", "companion.mission.service"}
    for m in core:
        assert not edges[m] & services, (m, edges[m] & services)
    for m in services - {"companion.assemble"}:
        assert "companion.daemon" not in edges[m], m
    who = {m for m, e in edges.items() if {"companion.daemon", "companion.status.service",
                                           "companion.mission.commands"} <= e}
    assert who == {"companion.assemble"}


def private_uses(path: Path) -> list[str]:
    """``x._name`` where x is not self or cls: a reach into another object's private state."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") \
                and not node.attr.startswith("__"):
            v = node.value
            if isinstance(v, ast.Name) and v.id in ("self", "cls"):
                continue
            out.append(f"{path.relative_to(ROOT)}:{node.lineno}: {ast.unparse(node)}")
    return out


# argparse's namespace carries the chosen subcommand's module under a name no option can take.
ALLOWED_PRIVATE = {"args._module"}


@pytest.mark.parametrize("package", PACKAGES)
def test_no_private_name_of_another_object(package: str) -> None:
    found = [u for p in modules(package).values() for u in private_uses(p)
             if u.rsplit(": ", 1)[1] not in ALLOWED_PRIVATE]
    assert found == []
