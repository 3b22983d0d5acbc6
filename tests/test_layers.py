"""The package's architecture as checks: the layers contract (import-linter), top-of-file imports of
helpers modules only, and modules short enough to read in one go."""

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HELPERS = ROOT / "helpers"
MAX_LINES = 550   # "about 500" (10 % slack): a module longer than this holds two concerns


def _modules():
    return sorted(p for p in HELPERS.rglob("*.py"))


def _function_local_helpers_imports(path: Path, root: Path = ROOT) -> list[str]:
    """``file:line`` (relative to ``root``) of every import of a helpers module inside a function or class body."""
    tree = ast.parse(path.read_text())
    found = []

    def visit(node, nested: bool):
        for child in ast.iter_child_nodes(node):
            inner = nested or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
            if nested and isinstance(child, ast.ImportFrom):
                if child.level > 0 or (child.module or "").split(".")[0] == "helpers":
                    found.append(f"{path.relative_to(root)}:{child.lineno}")
            elif nested and isinstance(child, ast.Import):
                if any(a.name.split(".")[0] == "helpers" for a in child.names):
                    found.append(f"{path.relative_to(root)}:{child.lineno}")
            visit(child, inner)

    visit(tree, False)
    return found


def test_layers_contract():
    """geometry <- data <- models <- scoring <- claims <- verdicts <- experiments <- viz <- exercises."""
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.fail("lint-imports is missing: run `bash scripts/setup_env.sh` (import-linter is in environment.txt)")
    run = subprocess.run([exe, "--config", str(ROOT / "pyproject.toml")], cwd=ROOT, capture_output=True,
                         text=True)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]


def test_no_function_local_helpers_imports():
    """A layer violation hidden inside a function is still one: helpers modules are imported at the top."""
    bad = [hit for p in _modules() for hit in _function_local_helpers_imports(p)]
    assert bad == [], "import these at the top of the module:\n" + "\n".join(bad)


def test_the_checker_sees_a_hidden_import(tmp_path):
    (tmp_path / "m.py").write_text("import os\n\ndef f():\n    from helpers import stats\n    return stats\n")
    assert _function_local_helpers_imports(tmp_path / "m.py", root=tmp_path) == ["m.py:4"]


def test_modules_read_in_one_go():
    long = {str(p.relative_to(ROOT)): n for p in _modules() if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert long == {}, f"modules over {MAX_LINES} lines (split by concern): {long}"
