"""The stairs run one way (docs/architecture.md, "Layers"), read from every import in the tree, function-local ones too:

* the ground floor, ``runtime/contracts/``, imports nothing of the project but itself;
* the parts (drivers, policy, calibration, sim_mocks and the runtime's own parts: motion core, ensembles, gripper,
  session loops, config, ...) never import the application layer;
* the application layer is the composition roots - runtime/stack.py's builder and what starts a stack from a command
  line, a test harness or a benchmark - and nothing else.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("runtime", "drivers", "policy", "calibration", "sim_mocks")

#: the application layer: each module that composes a stack, and why it is one
APP_LAYER = {
    "runtime/app.py": "cogact-run: starts every part a YAML names",
    "runtime/stack.py": "build_session_parts, the one builder",
    "runtime/preflight.py": "cogact-run's checks before anything starts (it resolves the policy as cogact-run does)",
    "runtime/cli/": "the command lines",
    "runtime/sim_time/": "cogact-eval / cogact-demos: sessions on simulated time",
    "runtime/bench/": "benchmarks that build stacks",
    "drivers/bench/": "benchmarks",
    "policy/bench/": "benchmarks",
    "calibration/wizard_cli.py": "cogact-calibrate",
    "calibration/wizard_session.py": "the wizard as a session's motion source (cogact-calibrate and the tests)",
    "calibration/bench.py": "a benchmark",
    "policy/serve_cli.py": "cogact-serve: starts a policy server",
    "policy/train_cli.py": "cogact-train",
    "sim_mocks/bench.py": "a benchmark",
    "sim_mocks/inprocess_session.py": "the in-process harness of the tests and benchmarks",
}


def _module(path: str) -> str:
    return path[:-3].replace("/", ".").removesuffix(".__init__")


def _is_app(path: str) -> bool:
    return any(path == p or (p.endswith("/") and path.startswith(p)) for p in APP_LAYER)


APP_MODULES = tuple(_module(p) if p.endswith(".py") else p.rstrip("/").replace("/", ".") for p in APP_LAYER)


def _sources() -> list[str]:
    return sorted(str(f.relative_to(ROOT)) for pkg in PACKAGES for f in (ROOT / pkg).rglob("*.py"))


def _project_imports(path: str) -> list[tuple[int, str]]:
    """(line, module) of every import of a project module in the file (absolute imports: the tree uses no others)."""
    tree = ast.parse((ROOT / path).read_text(), path)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}:{node.lineno}: relative import"
            names = [node.module or ""]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        out += [(node.lineno, n) for n in names if n.split(".")[0] in PACKAGES]
    return out


def _under(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def test_the_tree_is_read():
    srcs = _sources()
    assert len(srcs) > 200 and "runtime/contracts/devices.py" in srcs
    assert all((ROOT / p).exists() for p in APP_LAYER), [p for p in APP_LAYER if not (ROOT / p).exists()]


@pytest.mark.parametrize("path", [p for p in _sources() if p.startswith("runtime/contracts/")])
def test_the_ground_floor_imports_nothing_of_the_project(path):
    bad = [f"{path}:{line} imports {m}" for line, m in _project_imports(path) if not _under(m, "runtime.contracts")]
    assert not bad, bad


def test_no_part_imports_the_application_layer():
    bad = []
    for path in _sources():
        if _is_app(path):
            continue
        bad += [f"{path}:{line} imports {m}" for line, m in _project_imports(path)
                if any(_under(m, a) for a in APP_MODULES)]
    assert not bad, "a part reaches up into the application layer:\n" + "\n".join(bad)


def test_the_contracts_have_one_home():
    """The modules the contracts moved out of are gone (no second copy, no re-exporting shim)."""
    for old in ("drivers/base.py", "runtime/contracts.py", "runtime/clock.py", "runtime/cli/exit_codes.py"):
        assert not (ROOT / old).exists(), old


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    out: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            out |= {id(sub) for sub in ast.walk(node)}
    return out


def test_a_local_import_says_why():
    """Every file, the application layer's too, imports the project at the top of the file, where its dependencies
    show; an import inside a function (outside ``if TYPE_CHECKING:``) is there for a reason - a heavy or optional
    dependency, an import cycle - and says so in a comment on its line or the line above. In the application layer a
    fast start is such a reason when the comment names what it keeps from loading (torch, placo, zenoh, ...) before
    the command line or the YAML is checked."""
    bad = []
    for path in _sources():
        src = (ROOT / path).read_text()
        lines = src.splitlines()
        tree = ast.parse(src, path)
        skip = _type_checking_nodes(tree)
        for node in ast.walk(tree):
            if not isinstance(node, (ast.Import, ast.ImportFrom)) or node.col_offset == 0 or id(node) in skip:
                continue
            names = [node.module or ""] if isinstance(node, ast.ImportFrom) else [a.name for a in node.names]
            if not any(n.split(".")[0] in PACKAGES for n in names):
                continue
            here = "\n".join(lines[node.lineno - 1:node.end_lineno])
            above = lines[node.lineno - 2].strip() if node.lineno >= 2 else ""
            if "#" not in here and not above.startswith("#"):
                bad.append(f"{path}:{node.lineno}: {lines[node.lineno - 1].strip()}")
    assert not bad, "local imports without their reason:\n" + "\n".join(bad)
