"""The structure the code promises (docs/architecture.md), checked on the source itself.

- `offboard` (the product) never imports `sim` (the simulator) or `offboard_cli` (the command line
  that wires the two together); `sim` never imports `offboard_cli`;
- no import cycle anywhere, counting imports inside functions too;
- the pure core (`offboard/control`, `offboard/conversions/frames.py`, `sim/dynamics.py`) imports only the
  standard library, numpy and other pure modules;
- no module under `offboard/link` defines a MAVLink number that pymavlink already provides;
- no function is longer than 80 lines and no class longer than 300.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("offboard", "offboard_cli", "sim")
MAX_FUNCTION_LINES = 80
MAX_CLASS_LINES = 300
PURE = (
    "offboard.control",
    "offboard.conversions",
    "offboard.config.plant_params",
    "offboard.identification.fit",
    "offboard.reference",
    "sim.dynamics",
)
# The packages of `offboard`, bottom layer first: a package imports only packages of lower layers
# (one layer's packages not each other). A new package goes into the layer its imports put it in.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("control",),  # the paper's laws (pure)
    ("conversions", "command"),  # frames and thrust; a command's edges
    ("reference",),  # what the vehicle is asked to fly (pure)
    ("config",),  # typed, validated configs: schema, validation, presets, feasibility, loading
    ("link",),  # MAVLink
    ("kernel",),  # the outer law compiled (numba), with the references and the setpoint it mirrors
    ("fleet",),  # several vehicles: the formation, the board, the ground check
    ("runner",),  # one flight
    ("records",),  # what flights leave behind, and what is read back from it
    ("identification",),  # the inner loop's fits, from records and tlogs
)


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


MODULES = _modules()
TREES = {name: ast.parse(path.read_text(), str(path)) for name, path in MODULES.items()}


def _imported(name: str, tree: ast.Module) -> set[str]:
    """Every module `name` imports (anywhere in the file), as dotted names; `from a import b`
    counts as importing a.b when that is a module, else a. Parent packages are not implied."""
    is_pkg = MODULES[name].name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = name.split(".") if is_pkg else name.split(".")[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                out.add(sub if sub in MODULES else base)
    return out


GRAPH = {name: {m for m in _imported(name, tree) if m in MODULES} for name, tree in TREES.items()}
ALL_IMPORTS = {name: _imported(name, tree) for name, tree in TREES.items()}


def _in(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def test_the_product_does_not_import_the_simulator_or_the_cli():
    bad = [
        (m, dep)
        for m, deps in ALL_IMPORTS.items()
        if _in(m, "offboard")
        for dep in deps
        if _in(dep, "sim") or _in(dep, "offboard_cli")
    ]
    assert not bad, f"offboard must not import sim or offboard_cli: {bad}"


def test_the_simulator_does_not_import_the_cli():
    bad = [(m, d) for m, deps in ALL_IMPORTS.items() if _in(m, "sim") for d in deps if _in(d, "offboard_cli")]
    assert not bad, bad


def test_no_import_cycles():
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    cycles: list[list[str]] = []

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        stack.append(node)
        for dep in sorted(GRAPH[node]):
            if state.get(dep) == 1:
                cycles.append([*stack[stack.index(dep) :], dep])
            elif dep not in state:
                visit(dep, stack)
        stack.pop()
        state[node] = 2

    for node in sorted(GRAPH):
        if node not in state:
            visit(node, [])
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def _package_of(module: str) -> str | None:
    """The package of `offboard` a module belongs to ("control" for offboard.control.barrier);
    None for `offboard` itself and for anything outside it."""
    parts = module.split(".")
    return parts[1] if parts[0] == "offboard" and len(parts) > 1 else None


def test_offboard_has_no_loose_modules_and_every_package_has_a_layer():
    layered = {p for layer in LAYERS for p in layer}
    loose = sorted(m for m, path in MODULES.items() if _in(m, "offboard") and path.parent == ROOT / "offboard")
    assert loose == ["offboard"], f"modules beside offboard's packages: {loose[1:]} (put each in a package)"
    packages = {_package_of(m) for m in MODULES if _package_of(m)}
    assert packages <= layered, f"packages with no layer in LAYERS: {sorted(packages - layered)}"
    silent = [
        p for p in sorted(packages) if f"offboard.{p}" not in TREES or not ast.get_docstring(TREES[f"offboard.{p}"])
    ]
    assert not silent, f"packages whose __init__.py is missing or says nothing of what they hold: {silent}"


def test_the_packages_of_offboard_import_only_the_layers_below():
    rank = {p: i for i, layer in enumerate(LAYERS) for p in layer}
    bad = []
    for m, deps in GRAPH.items():
        pkg = _package_of(m)
        if pkg is None:
            continue
        for dep in deps:
            other = _package_of(dep)
            if other is None or other == pkg or pkg not in rank or other not in rank:
                continue  # (a package with no layer fails the test above)
            if not rank[other] < rank[pkg]:
                bad.append(f"{m} -> {dep} (layer {rank[pkg]} imports layer {rank[other]})")
    assert not bad, "imports against the layering:\n" + "\n".join(sorted(bad))


# packages whose __init__ is a docstring only (runner/, link/, control/ keep their own exports)
DOCSTRING_ONLY_INITS = ("command", "config", "conversions", "fleet", "identification", "records", "reference")


def test_the_package_inits_import_nothing():
    """No re-exports: an importer names the module that defines what it uses, and importing
    offboard.config.default_path (a command line's --help) loads no configuration machinery."""
    bad = {f"offboard.{p}": sorted(ALL_IMPORTS[f"offboard.{p}"] - {"__future__"}) for p in DOCSTRING_ONLY_INITS}
    assert not any(bad.values()), bad


def test_the_pure_core_imports_only_the_standard_library_numpy_and_pure_modules():
    bad = []
    for m, deps in ALL_IMPORTS.items():
        if not any(_in(m, p) for p in PURE):
            continue
        for dep in deps:
            top = dep.split(".")[0]
            if top in sys.stdlib_module_names or top == "numpy" or any(_in(dep, p) for p in PURE):
                continue
            bad.append((m, dep))
    assert not bad, bad


def _pymavlink_numbers() -> dict[str, int]:
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import ardupilotmega as dialect

    out = {}
    for src in (dialect, mavutil):
        for key in dir(src):
            value = getattr(src, key)
            if key.isupper() and isinstance(value, int) and not isinstance(value, bool):
                out[key] = value
    return out


def _int_literal(node: ast.expr) -> int | None:
    if isinstance(node, ast.Constant) and type(node.value) is int:
        return node.value
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.LShift | ast.BitOr):
        left, right = _int_literal(node.left), _int_literal(node.right)
        if left is not None and right is not None:
            return left << right if isinstance(node.op, ast.LShift) else left | right
    return None


def _hand_written_numbers(tree: ast.Module) -> list[tuple[str, int, int]]:
    """(name, value, line) of integer constants at module level and in class bodies."""
    out = []
    scopes = [tree.body] + [n.body for n in tree.body if isinstance(n, ast.ClassDef)]
    for body in scopes:
        for node in body:
            targets = []
            if isinstance(node, ast.Assign):
                targets, value = node.targets, node.value
            elif isinstance(node, ast.AnnAssign) and node.value is not None:
                targets, value = [node.target], node.value
            number = _int_literal(value) if targets else None
            if number is None:
                continue
            out.extend((t.id, number, node.lineno) for t in targets if isinstance(t, ast.Name))
    return out


def _int_to_str_tables(tree: ast.Module) -> list[tuple[str, int]]:
    """Module-level dicts from numbers (literals or named constants) to strings: name tables that
    pymavlink already has (`enums[...][n].name`)."""
    out = []
    for node in tree.body:
        if not (isinstance(node, ast.Assign) and isinstance(node.value, ast.Dict) and node.value.keys):
            continue
        keys, values = node.value.keys, node.value.values
        numbers = all(
            k is not None and (_int_literal(k) is not None or isinstance(k, ast.Name | ast.Attribute)) for k in keys
        )
        names = all(isinstance(v, ast.Constant) and isinstance(v.value, str) for v in values)
        if numbers and names:
            out.extend((t.id, node.lineno) for t in node.targets if isinstance(t, ast.Name))
    return out


def test_the_link_takes_mavlink_numbers_from_pymavlink():
    known = _pymavlink_numbers()
    by_suffix: dict[str, list[tuple[str, int]]] = {}
    for key, value in known.items():
        parts = key.split("_")
        for i in range(len(parts)):
            by_suffix.setdefault("_".join(parts[i:]), []).append((key, value))
    bad = []
    for m, tree in TREES.items():
        if not _in(m, "offboard.link"):
            continue
        for name, value, line in _hand_written_numbers(tree):
            twins = [k for k, v in by_suffix.get(name, []) if v == value]
            if twins:
                bad.append(f"{MODULES[m].relative_to(ROOT)}:{line} {name} = {value} (pymavlink: {twins[0]})")
        bad.extend(
            f"{MODULES[m].relative_to(ROOT)}:{line} {name}: a table of names by number (use pymavlink's enums)"
            for name, line in _int_to_str_tables(tree)
        )
    assert not bad, "\n".join(bad)


def _lengths(kind: type) -> list[tuple[str, int]]:
    out = []
    for m, tree in TREES.items():
        for node in ast.walk(tree):
            if isinstance(node, kind):
                out.append(
                    (f"{MODULES[m].relative_to(ROOT)}:{node.lineno} {node.name}", node.end_lineno - node.lineno + 1)
                )
    return out


@pytest.mark.parametrize(
    ("kind", "limit"),
    [((ast.FunctionDef, ast.AsyncFunctionDef), MAX_FUNCTION_LINES), (ast.ClassDef, MAX_CLASS_LINES)],
    ids=["functions", "classes"],
)
def test_no_function_or_class_is_too_long(kind, limit):
    too_long = [f"{where}: {n} lines" for where, n in _lengths(kind) if n > limit]
    assert not too_long, f"longer than {limit} lines:\n" + "\n".join(too_long)


HEAVY = ("numpy", "matplotlib", "numba", "pyarrow", "dask", "pymavlink", "mavsdk", "bokeh")
_HELP_IMPORTS = """
import contextlib, io, json, sys
import offboard_cli
names = [a for a in offboard_cli.build_parser()._actions if hasattr(a, "choices") and isinstance(a.choices, dict)]
for command in [None, *names[0].choices]:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):
        offboard_cli.main(["--help"] if command is None else [command, "--help"])
print(json.dumps(sorted({m.split(".")[0] for m in sys.modules})))
"""


def test_the_command_line_helps_without_loading_the_heavy_libraries():
    """`offboard --help` and every `offboard SUB --help` import none of numpy, matplotlib, numba,
    pyarrow, dask, pymavlink, mavsdk (issue 19: start-up; a command loads them when it runs)."""
    import json
    import subprocess

    out = subprocess.run([sys.executable, "-c", _HELP_IMPORTS], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    loaded = set(json.loads(out.stdout.splitlines()[-1]))
    assert "offboard_cli" in loaded and "sim" in loaded  # it did build the parsers
    assert not loaded & set(HEAVY), f"--help imported {sorted(loaded & set(HEAVY))}"
