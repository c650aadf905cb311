"""tools/ stays a set of thin scripts over the package's experiment harness."""
import ast
import os

TOOLS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tools")
MAX_SCRIPT_LINES = 250
MAX_TOTAL_LINES = 2100


def _scripts():
    return sorted(n for n in os.listdir(TOOLS) if n.endswith(".py"))


def _lines(name):
    with open(os.path.join(TOOLS, name), encoding="utf-8") as f:
        return sum(1 for _ in f)


def test_scripts_are_short():
    long = {n: _lines(n) for n in _scripts() if _lines(n) > MAX_SCRIPT_LINES}
    assert not long, f"scripts over {MAX_SCRIPT_LINES} lines: {long}"
    assert sum(_lines(n) for n in _scripts()) < MAX_TOTAL_LINES


def test_no_script_imports_a_private_name():
    """Shared logic lives in the package under public names, not in another script."""
    offenders = []
    for name in _scripts():
        with open(os.path.join(TOOLS, name), encoding="utf-8") as f:
            tree = ast.parse(f.read())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                offenders += [f"{name}: {node.module}.{a.name}" for a in node.names
                              if a.name.startswith("_")]
    assert not offenders
