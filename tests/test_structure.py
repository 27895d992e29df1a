"""Rules of the code's shape, read from the source with ``ast``: imports flow one way (terrain -> scene ->
kernels -> env -> learner -> evaluation / cli), and no kernel launch takes more than 12 positional arguments
(group them in a ``@wp.struct``)."""

import ast
from pathlib import Path

import pytest

import afr_newton

PKG = Path(afr_newton.__file__).resolve().parent
ROOT = PKG.parent
LEARNER = {"ppo", "runner", "networks", "storage", "exploration", "symmetry", "distributed", "rsl_rl_env"}
CLI = {"cli", "train"}  # train.py is the torchrun entry point of the CLI
ABOVE_ENV = LEARNER | CLI | {"evaluate", "export", "viewer", "checkpoint", "logger"}
MAX_LAUNCH_ARGS = 12


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported(path: Path) -> set[str]:
    """Every module ``path`` imports, relative imports resolved (``from . import x`` also names ``pkg.x``)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{base}.{node.module}" if node.module else base
            else:
                base = node.module
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)
    return out


def offending(path: Path, forbidden: set[str]) -> list[str]:
    names = {f"afr_newton.{m}" for m in forbidden}
    return sorted(i for i in imported(path) if any(i == n or i.startswith(n + ".") for n in names))


def package_files(*under: str) -> list[Path]:
    return sorted(p for d in under for p in (PKG / d).rglob("*.py"))


def test_the_import_resolver_sees_relative_imports():
    assert "afr_newton.cli" in imported(PKG / "train.py")
    assert "afr_newton.kernels.contacts" in imported(PKG / "kernels" / "rewards.py")
    assert "afr_newton.kernels.rewards" in imported(PKG / "env.py")


@pytest.mark.parametrize("path", package_files("kernels", "terrain"), ids=lambda p: module_name(p))
def test_kernels_and_terrain_import_nothing_above_them(path):
    assert offending(path, {"env", "scene"} | ABOVE_ENV) == []


def test_the_env_does_not_import_the_learner():
    assert offending(PKG / "env.py", ABOVE_ENV) == []


def test_nothing_in_the_package_imports_the_cli():
    users = {module_name(p): offending(p, CLI) for p in package_files(".") if p.stem not in CLI}
    assert {m: found for m, found in users.items() if found} == {}


def launch_inputs(call: ast.Call) -> ast.AST | None:
    """The inputs of a ``wp.launch(kernel, dim, inputs)`` or ``self._launch(kernel, dim, inputs)`` call."""
    f = call.func
    if not (isinstance(f, ast.Attribute) and f.attr in ("launch", "_launch")):
        return None
    if f.attr == "launch" and not (isinstance(f.value, ast.Name) and f.value.id == "wp"):
        return None
    for kw in call.keywords:
        if kw.arg == "inputs":
            return kw.value
    return call.args[2] if len(call.args) > 2 else None


def test_no_kernel_launch_has_more_than_12_positional_arguments():
    files = [*package_files("."), *sorted((ROOT / "tests").glob("*.py")), *sorted((ROOT / "benchmarks").glob("*.py"))]
    launches, too_long = 0, []
    for path in files:
        for node in ast.walk(ast.parse(path.read_text())):
            inputs = launch_inputs(node) if isinstance(node, ast.Call) else None
            if not isinstance(inputs, (ast.List, ast.Tuple)):
                continue  # a wrapper passing a list through (env._launch) is checked where the list is written
            launches += 1
            where = f"{path.relative_to(ROOT)}:{node.lineno}"
            if any(isinstance(e, ast.Starred) for e in inputs.elts):
                too_long.append(f"{where}: *args (spell the arguments out)")
            elif len(inputs.elts) > MAX_LAUNCH_ARGS:
                too_long.append(f"{where}: {len(inputs.elts)} arguments")
    assert launches > 40  # the parser really finds the launches
    assert too_long == []
