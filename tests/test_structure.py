"""The source tree's shape (DESIGN section 6): no import loops, no hidden imports.

Files are split by concern, not by a line count: ruff's complexity and size rules
(pyproject.toml) measure the functions.

Read from the code with ``ast`` (nothing is imported or run), over every module under
``src/brakedist``. The import checks carry the list of what is known not to meet them
yet, with its owner; an entry that no longer applies fails too, so the lists only shrink.
No function in ``src/`` is over 80 lines, with no exception.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
PKG = SRC / "brakedist"

#: Import loops known today (sorted module names of the loop -> owner).
KNOWN_CYCLES: dict[tuple[str, ...], str] = {}

#: Files whose imports inside functions are not all explained yet (path -> owner).
UNEXPLAINED_OK: dict[str, str] = {}


def _files() -> list[Path]:
    return sorted(p for p in PKG.rglob("*.py") if "egg-info" not in str(p))


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _targets(path: Path, tree: ast.Module, modules: set[str]) -> set[str]:
    """The project modules a file imports, anywhere in it (functions and TYPE_CHECKING too).

    ``from pkg import name`` counts as importing ``pkg.name`` where that is a module, else
    ``pkg``. Importing ``a.b`` is not counted as importing ``a``: a package's
    ``__init__`` that imports its modules (as ``brakedist.models`` does) makes no loop.
    """
    me = _module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name in modules)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for a in node.names:
                if f"{mod}.{a.name}" in modules:
                    out.add(f"{mod}.{a.name}")
                elif mod in modules:
                    out.add(mod)
    out.discard(me)
    return out


def _graph() -> dict[str, set[str]]:
    files = _files()
    modules = {_module_name(p) for p in files}
    return {_module_name(p): _targets(p, ast.parse(p.read_text()), modules) for p in files}


def _cycles(graph: dict[str, set[str]]) -> set[tuple[str, ...]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: set[tuple[str, ...]] = set()

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.add(tuple(sorted(comp)))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_cycle_finder_finds_a_loop_and_only_loops():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert _cycles(g) == {("a", "b", "c")}
    assert _cycles({"a": {"b"}, "b": set()}) == set()


def test_the_import_walker_sees_every_kind_of_import(tmp_path: Path):
    code = (
        "from typing import TYPE_CHECKING\n"
        "import brakedist.units\n"
        "from brakedist.data import cache\n"
        "from brakedist.io import atomic_write\n"
        "if TYPE_CHECKING:\n"
        "    from brakedist.errors import InputError\n"
        "def f():\n"
        "    from . import index_files\n"
    )
    path = PKG / "data" / "layout.py"  # any module of a package, for the relative import
    modules = {
        "brakedist.units",
        "brakedist.data",
        "brakedist.data.cache",
        "brakedist.data.index_files",
        "brakedist.io",
        "brakedist.errors",
    }
    assert _targets(path, ast.parse(code), modules) == modules - {"brakedist.data"}


def test_no_import_loops():
    found = _cycles(_graph())
    new = {c: "" for c in found if c not in KNOWN_CYCLES}
    gone = [c for c in KNOWN_CYCLES if c not in found]
    assert not new, f"import loops: {sorted(new)}"
    assert not gone, f"no longer loops, remove from KNOWN_CYCLES: {gone}"


def _explained(lines: list[str], lineno: int) -> bool:
    """A ``#`` comment on the import's line, or above the run of imports it belongs to."""
    if "#" in lines[lineno - 1]:
        return True
    i = lineno - 2
    while i >= 0 and lines[i].strip().startswith(("import ", "from ")):
        i -= 1
    return i >= 0 and lines[i].strip().startswith("#")


def _function_imports() -> list[tuple[str, int, str, bool]]:
    """Every import inside a function: (file, line, statement, has a reason beside it)."""
    out = []
    for p in _files():
        lines = p.read_text().splitlines()
        for fn in ast.walk(ast.parse("\n".join(lines))):
            if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            for node in ast.walk(fn):
                if isinstance(node, ast.Import | ast.ImportFrom):
                    stmt = " ".join(ln.strip() for ln in lines[node.lineno - 1 : node.end_lineno])
                    reason = _explained(lines, node.lineno)
                    out.append((str(p.relative_to(PKG)), node.lineno, stmt, reason))
    return sorted(set(out))


def test_a_comment_above_a_run_of_imports_explains_them_all():
    lines = ["def f():", "    # why", "    import a", "    import b", "", "    import c"]
    assert [_explained(lines, n) for n in (3, 4, 6)] == [True, True, False]


def test_imports_inside_functions_say_why():
    found = _function_imports()
    bare = {f for f, _, _, reason in found if not reason}
    new = sorted((f, n, s) for f, n, s, reason in found if not reason and f not in UNEXPLAINED_OK)
    stale = sorted(set(UNEXPLAINED_OK) - bare)
    assert not new, f"imports inside functions with no '# reason' beside them: {new}"
    assert not stale, f"all explained now (or gone), remove from UNEXPLAINED_OK: {stale}"


def test_the_model_registry_imports_no_model():
    # As in timm: the models register themselves; the package lists them (MODEL_MODULES)
    # and imports them when the registry is first asked, not when the package loads, so
    # the order tracker's modules load without torch (tests/test_runtime.py).
    from brakedist.models import MODEL_MODULES

    g = _graph()
    models = {
        m for m in g if m.startswith("brakedist.models.") and m != "brakedist.models.registry"
    }
    assert not g["brakedist.models.registry"] & models
    assert not g["brakedist.models"] & models
    registering = {p.stem for p in (PKG / "models").glob("*.py") if "@register(" in p.read_text()}
    registering |= {
        p.parent.name
        for p in (PKG / "models").glob("*/__init__.py")
        if "@register_tracker(" in p.read_text()
    }
    assert registering == set(MODEL_MODULES) == {"linear", "ours", "resnet", "ordertrack"}


def test_the_contract_loads_no_pyarrow_and_the_models_package_fills_the_registry():
    # brakedist.data resolves its names lazily, so the models (which take PAPER_LENGTH from
    # the contract) and the CLI's --help do not pay for pyarrow.
    code = (
        "import sys\n"
        "import brakedist.data.layout\n"
        "assert 'pyarrow' not in sys.modules, 'pyarrow loaded'\n"
        "from brakedist.models.registry import model_names\n"
        "print(' '.join(model_names()))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    ).stdout.split()
    assert {"linear", "resnet1d", "resnet2d", "specnet", "physnet", "resnet1d_gap"} <= set(out)


def test_a_trackers_name_and_its_training_load_no_torch(tmp_path):
    """The order tracker is NumPy and SciPy: looking it up, building it and `train` on a
    data set with it must not import torch (seconds; the torch-free runtime serves it)."""
    from conftest import write_tiny_dataset

    ds = write_tiny_dataset(tmp_path / "tiny")
    code = (
        "import sys\n"
        "from brakedist.models.registry import create_model, model_kind\n"
        "assert model_kind('ordertrack+context') == 'tracker'\n"
        "create_model('ordertrack', 6288, 25000.0)\n"
        "assert 'torch' not in sys.modules, 'the registry loaded torch'\n"
        "from brakedist.cli import main\n"
        f"sys.argv = ['brakedist', 'train', {str(ds)!r}, '--out', {str(tmp_path / 'run')!r},"
        " '--quiet']\n"
        "try:\n    main()\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
        "print('torch' in sys.modules, 'lightning' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-2:] == ["False", "False"], out.stdout
    assert (tmp_path / "run" / "model.npz").is_file()


def test_help_pages_name_what_their_owners_list_and_load_no_torch():
    """`train --help` names the models, presets, profiles and loggers from a written-out
    list (asking their owners loads torch and Lightning: seconds for a help page); each list
    must be what its owner lists, in its order, and drawing the help must load neither."""
    from brakedist.cli import learn_cmds

    assert set(learn_cmds.HELP_CHOICES) == set(learn_cmds.HELP_OWNERS)
    for name, owner in learn_cmds.HELP_OWNERS.items():
        assert tuple(owner()) == learn_cmds.HELP_CHOICES[name], name
    code = (
        "import sys\n"
        "from brakedist.cli import main\n"
        "sys.argv = ['brakedist', 'train', '--help']\n"
        "try:\n    main()\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
        "print('torch' in sys.modules, 'lightning' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-2:] == ["False", "False"], out.stdout[-500:]
    assert "ordertrack+context" in out.stdout and "tensorboard" in out.stdout


#: The longest a function under src/ may be, in lines (signature and docstring included).
MAX_FUNCTION_LINES = 80


def _long_functions(limit: int) -> list[tuple[str, str, int]]:
    out = []
    for p in _files():
        for fn in ast.walk(ast.parse(p.read_text())):
            if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
                start = min([fn.lineno] + [d.lineno for d in fn.decorator_list])
                n = fn.end_lineno - start + 1
                if n > limit:
                    out.append((str(p.relative_to(PKG)), fn.name, n))
    return sorted(out)


def test_the_length_check_counts_a_function_from_its_decorator_to_its_end(tmp_path):
    tree = ast.parse("@dec\ndef f():\n    x = 1\n    return x\n")
    (fn,) = tree.body
    assert fn.end_lineno - min(fn.lineno, fn.decorator_list[0].lineno) + 1 == 4


def test_no_function_in_src_is_longer_than_80_lines():
    found = _long_functions(MAX_FUNCTION_LINES)
    assert not found, f"functions over {MAX_FUNCTION_LINES} lines: {found}"
