"""The package's shape: no import cycle (function-local imports included), no file over 600 lines in
jaxarm/ or tuning/, __init__ files that only re-export, and no constant defined twice."""

import ast
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGES = ("jaxarm", "tuning")
MAX_LINES = 600


def _modules():
    out = {}
    for pkg in PACKAGES:
        for folder, _, files in os.walk(os.path.join(ROOT, pkg)):
            for f in files:
                if f.endswith(".py"):
                    path = os.path.join(folder, f)
                    rel = os.path.relpath(path, ROOT)[:-3].replace(os.sep, ".")
                    out[rel[: -len(".__init__")] if rel.endswith(".__init__") else rel] = path
    return out


def _imports(path, name, modules):
    """Project modules ``name`` imports anywhere in its file (module level or inside functions), but
    for the annotations-only imports under ``if TYPE_CHECKING:``."""
    tree = ast.parse(open(path).read())
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            node.body = []
    found = set()
    package = name if path.endswith("__init__.py") else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            targets = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in modules:
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def test_no_import_cycle():
    modules = _modules()
    graph = {m: _imports(p, m, modules) for m, p in modules.items()}
    # a package's __init__ that re-exports its submodules is not a cycle with them
    for m in graph:
        graph[m] = {t for t in graph[m] if not (m.startswith(t + ".") and t in modules)}
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == "open":
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(t):] + [t]))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_no_file_over_600_lines():
    long = {p: n for p in _modules().values() if (n := sum(1 for _ in open(p))) > MAX_LINES}
    assert not long, long


def test_init_files_only_re_export():
    for name, path in _modules().items():
        if not path.endswith("__init__.py"):
            continue
        for node in ast.parse(open(path).read()).body:
            ok = isinstance(node, (ast.Import, ast.ImportFrom)) or (
                isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant))  # the docstring
            ok = ok or (isinstance(node, ast.Assign) and all(isinstance(t, ast.Name) and t.id in ("__all__",
                                                                                                 "__version__")
                                                             for t in node.targets))
            assert ok, f"{path}:{node.lineno}: an __init__ file defines something ({type(node).__name__})"


def test_no_constant_defined_twice():
    """A module-level UPPER_CASE name bound to a literal is bound to that value in one module only."""
    seen = {}
    for name, path in _modules().items():
        for node in ast.parse(open(path).read()).body:
            if not isinstance(node, ast.Assign) or len(node.targets) != 1 or not isinstance(node.targets[0], ast.Name):
                continue
            const = node.targets[0].id
            if not const.isupper() or const.startswith("__"):
                continue
            try:
                value = ast.literal_eval(node.value)
            except ValueError:
                continue
            key = (const, repr(value))
            assert key not in seen, f"{const} = {value!r} in {seen.get(key)} and {name}"
            seen[key] = name
