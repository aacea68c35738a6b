"""Import directions between the three packages, and no import cycles between files.

The layout (DESIGN.md §1): ``ed_jax`` is the library and imports neither ``data_pipelines``
nor ``experiments``; ``data_pipelines`` may use ``ed_jax`` but not ``experiments``; the
scripts in ``experiments/`` share code through ``ed_jax``, ``experiments/configs`` and helper
modules (``experiments/bench/common.py``), never by importing one another. Every import
counts: top level or inside a function, ``import x`` or ``from x import y``, relative ones
resolved. A failure lists each offending import as ``file:line imports module``.
"""

from __future__ import annotations

import ast
import dataclasses
import pathlib

import pytest

from tests.helpers import REPO_ROOT

PACKAGES = ("ed_jax", "data_pipelines", "experiments")


@dataclasses.dataclass(frozen=True)
class Import:
    """One imported module: ``file`` (relative to the root) line ``line`` imports ``module``."""

    file: str
    line: int
    module: str  # dotted name, relative imports resolved
    importer: str  # dotted name of the importing module

    def __str__(self):
        return f"{self.file}:{self.line} imports {self.module}"


def module_files(root: pathlib.Path, packages=PACKAGES) -> dict[str, pathlib.Path]:
    """Dotted module name -> file, for every .py file of ``packages`` under ``root``.

    A package is named by its ``__init__.py`` (``ed_jax.train`` -> ``ed_jax/train/__init__.py``).
    """
    out = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if "__pycache__" in parts:
                continue
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _resolve_relative(importer: str, is_package: bool, level: int, module: str | None) -> str:
    package = importer.split(".") if is_package else importer.split(".")[:-1]
    if level > 1:
        package = package[: len(package) - (level - 1)]
    return ".".join([*package, *([module] if module else [])])


def imports_of(root: pathlib.Path, name: str, path: pathlib.Path, known) -> list[Import]:
    """Every module that file ``path`` (module ``name``) imports, anywhere in it.

    ``from pkg import x`` imports ``pkg.x`` where that is a module in ``known``, else ``pkg``.
    """
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    file = path.relative_to(root).as_posix()
    is_package = path.name == "__init__.py"
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = (
                _resolve_relative(name, is_package, node.level, node.module)
                if node.level
                else node.module
            )
            targets = []
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                targets.append(sub if alias.name != "*" and sub in known else base)
        else:
            continue
        for target in dict.fromkeys(targets):  # `from pkg import a, b`: pkg once
            out.append(Import(file, node.lineno, target, name))
    return out


def all_imports(root: pathlib.Path = REPO_ROOT, packages=PACKAGES) -> list[Import]:
    files = module_files(root, packages)
    out = []
    for name, path in files.items():
        out.extend(imports_of(root, name, path, files))
    return sorted(out, key=lambda i: (i.file, i.line, i.module))


def _in(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def internal_target(module: str, known) -> str | None:
    """The file an import of ``module`` names: ``module`` itself, else its nearest parent in
    ``known`` (for an import of a module that is no file, reported by
    :func:`test_internal_imports_name_existing_modules`); None for imports from outside."""
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        candidate = ".".join(parts[:n])
        if candidate in known:
            return candidate
    return None


def is_script(path: pathlib.Path) -> bool:
    """Whether a module is run as a program (has an ``if __name__ == "__main__":`` block)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.If) and isinstance(node.test, ast.Compare):
            names = {
                getattr(n, "id", None) or getattr(n, "value", None)
                for n in (node.test.left, *node.test.comparators)
            }
            if {"__name__", "__main__"} <= names:
                return True
    return False


def script_modules(files: dict[str, pathlib.Path]) -> set[str]:
    """The programs of ``experiments/`` (configs and helper modules are not programs)."""
    return {
        name
        for name, path in files.items()
        if _in(name, "experiments")
        and not _in(name, "experiments.configs")
        and path.name != "__init__.py"
        and is_script(path)
    }


def direction_violations(imports, importer_package: str, forbidden) -> list[Import]:
    return [
        i
        for i in imports
        if _in(i.importer, importer_package) and any(_in(i.module, f) for f in forbidden)
    ]


def script_violations(imports, files) -> list[Import]:
    scripts = script_modules(files)
    out = []
    for i in imports:
        if not _in(i.importer, "experiments"):
            continue
        target = internal_target(i.module, files)
        if target in scripts and target != i.importer:
            out.append(i)
    return out


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components (iterative: no recursion limit)."""
    index, low, on_stack, stack, components = {}, {}, set(), [], []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                components.append(sorted(component))
    return components


def _shortest_cycle(start: str, graph: dict[str, set[str]], members: set[str]) -> list[str]:
    paths = {start: [start]}
    frontier = [start]
    while frontier:
        nxt = []
        for node in frontier:
            for child in sorted(graph[node] & members):
                if child == start:
                    return paths[node] + [start]
                if child not in paths:
                    paths[child] = paths[node] + [child]
                    nxt.append(child)
        frontier = nxt
    return [start]


def import_cycles(imports, files) -> list[str]:
    """One message per strongly connected component of more than one file."""
    graph: dict[str, set[str]] = {name: set() for name in files}
    edges: dict[tuple[str, str], list[Import]] = {}
    for i in imports:
        target = internal_target(i.module, files)
        if target is None or target == i.importer:
            continue
        graph[i.importer].add(target)
        edges.setdefault((i.importer, target), []).append(i)
    file_of = {i.importer: i.file for i in imports}
    messages = []
    for component in strongly_connected(graph):
        if len(component) < 2:
            continue
        members = set(component)
        cycle = _shortest_cycle(component[0], graph, members)
        lines = [
            f"import cycle between {len(component)} files "
            f"({' -> '.join(cycle)}): " + ", ".join(file_of[m] for m in component)
        ]
        for (a, b), found in sorted(edges.items()):
            if a in members and b in members:
                lines += [f"  {i}" for i in found]
        messages.append("\n".join(lines))
    return messages


def missing_modules(imports, files) -> list[Import]:
    """Imports naming a module of the three packages that is no file (moved or renamed).

    For ``from pkg import name`` that is ``pkg`` (``name`` may be an attribute).
    """
    return [i for i in imports if any(_in(i.module, p) for p in PACKAGES) and i.module not in files]


def _fail_listing(what: str, found) -> None:
    if found:
        pytest.fail(f"{what} ({len(found)}):\n" + "\n".join(f"  {i}" for i in found))


@pytest.fixture(scope="module")
def layout():
    files = module_files(REPO_ROOT)
    assert set(PACKAGES) <= set(files), f"packages not found under {REPO_ROOT}"
    return files, all_imports(REPO_ROOT)


def test_ed_jax_imports_neither_data_pipelines_nor_experiments(layout):
    _, imports = layout
    _fail_listing(
        "ed_jax (the library) imports data_pipelines or experiments",
        direction_violations(imports, "ed_jax", ("data_pipelines", "experiments")),
    )


def test_data_pipelines_does_not_import_experiments(layout):
    _, imports = layout
    _fail_listing(
        "data_pipelines imports experiments",
        direction_violations(imports, "data_pipelines", ("experiments",)),
    )


def test_experiment_scripts_do_not_import_one_another(layout):
    files, imports = layout
    _fail_listing(
        "a module of experiments/ imports one of its programs (share code through ed_jax, "
        "experiments/configs or a helper module instead)",
        script_violations(imports, files),
    )


def test_no_import_cycle_between_files(layout):
    files, imports = layout
    cycles = import_cycles(imports, files)
    if cycles:
        pytest.fail(f"{len(cycles)} import cycle(s):\n" + "\n".join(cycles))


def test_internal_imports_name_existing_modules(layout):
    # Imports inside functions run only when the function does: a module moved by a
    # refactor would otherwise break them silently.
    files, imports = layout
    _fail_listing(
        "imports of a module that does not exist (moved or renamed?)",
        missing_modules(imports, files),
    )


# --- The checker itself, on a miniature tree --------------------------------------------------


def _write(root: pathlib.Path, files: dict[str, str]) -> None:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_checker_resolves_every_form_of_import(tmp_path):
    _write(
        tmp_path,
        {
            "ed_jax/__init__.py": "",
            "ed_jax/a.py": "from . import b\nfrom .sub import c as cc, VALUE\n",
            "ed_jax/b.py": "def f():\n    import data_pipelines.x\n",
            "ed_jax/sub/__init__.py": "from ..a import thing\nVALUE = 1\n",
            "ed_jax/sub/c.py": "from .. import b\nimport ed_jax.sub\n",
            "data_pipelines/__init__.py": "",
            "data_pipelines/x.py": "from experiments import tool\nimport numpy\n",
            "experiments/__init__.py": "",
            "experiments/tool.py": (
                "from experiments.configs import tiny\nif __name__ == '__main__':\n    pass\n"
            ),
            "experiments/other.py": "def main():\n    from experiments.tool import main\n"
            "if __name__ == '__main__':\n    main()\n",
            "experiments/configs/__init__.py": "from experiments.configs import tiny\n",
            "experiments/configs/tiny.py": "",
        },
    )
    files = module_files(tmp_path)
    imports = all_imports(tmp_path)
    by_file = {}
    for i in imports:
        by_file.setdefault(i.file, []).append((i.line, i.module))
    assert by_file["ed_jax/a.py"] == [(1, "ed_jax.b"), (2, "ed_jax.sub"), (2, "ed_jax.sub.c")]
    assert by_file["ed_jax/b.py"] == [(2, "data_pipelines.x")]  # inside a function
    assert by_file["ed_jax/sub/__init__.py"] == [(1, "ed_jax.a")]  # relative from a package
    assert by_file["ed_jax/sub/c.py"] == [(1, "ed_jax.b"), (2, "ed_jax.sub")]
    assert by_file["data_pipelines/x.py"] == [(1, "experiments.tool"), (2, "numpy")]

    assert [str(i) for i in direction_violations(imports, "ed_jax", ("data_pipelines",))] == [
        "ed_jax/b.py:2 imports data_pipelines.x"
    ]
    assert [str(i) for i in direction_violations(imports, "data_pipelines", ("experiments",))] == [
        "data_pipelines/x.py:1 imports experiments.tool"
    ]
    assert script_modules(files) == {"experiments.tool", "experiments.other"}
    assert [str(i) for i in script_violations(imports, files)] == [
        "experiments/other.py:2 imports experiments.tool"
    ]
    # a -> sub (its __init__) -> a, and a -> sub.c -> b, sub.c -> sub -> a -> sub.c.
    (message,) = import_cycles(imports, files)
    assert "between 3 files" in message
    assert "ed_jax/a.py:2 imports ed_jax.sub\n" in message
    assert "ed_jax/sub/__init__.py:1 imports ed_jax.a" in message
    assert "ed_jax/sub/c.py:2 imports ed_jax.sub" in message
    assert "ed_jax/b.py" not in message  # b imports nothing of the three files back
    assert missing_modules(imports, files) == []
    broken = Import("ed_jax/b.py", 9, "ed_jax.moved.module", "ed_jax.b")
    assert missing_modules([broken], files) == [broken]


def test_strongly_connected_components():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": {"e"}}
    assert sorted(strongly_connected(graph)) == [["a", "b", "c"], ["d"], ["e"]]
    assert _shortest_cycle("a", graph, {"a", "b", "c"}) == ["a", "b", "c", "a"]
