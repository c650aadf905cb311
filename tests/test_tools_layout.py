"""tools/ is a package beside the library: scripts run as ``python -m tools.<name>`` from the
repository root, its harness (tools/lab) uses the library's public names only, and nothing in
it edits ``sys.path``."""
import ast
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOOLS = os.path.join(ROOT, "tools")


def _modules():
    """{path relative to the root: AST} of every module under tools/."""
    out = {}
    for folder, _, files in os.walk(TOOLS):
        for name in sorted(files):
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                with open(path, encoding="utf-8") as f:
                    out[os.path.relpath(path, ROOT)] = ast.parse(f.read())
    return out


def test_tools_is_a_package_with_its_harness():
    for folder, dirs, files in os.walk(TOOLS):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        if any(n.endswith(".py") for n in files):
            assert "__init__.py" in files, f"{os.path.relpath(folder, ROOT)} is not a package"


def test_no_tool_imports_a_private_name():
    """Shared logic lives under public names (the library's, or tools/lab's), not in a script."""
    offenders = []
    for path, tree in _modules().items():
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module != "__future__":
                offenders += [f"{path}: {node.module}.{a.name}" for a in node.names
                              if a.name.startswith("_")]
                offenders += [f"{path}: {node.module}" for part in node.module.split(".")
                              if part.startswith("_")]
    assert not offenders


def test_no_tool_edits_sys_path():
    offenders = [path for path, tree in _modules().items() for node in ast.walk(tree)
                 if isinstance(node, ast.Attribute) and node.attr == "path"
                 and isinstance(node.value, ast.Name) and node.value.id == "sys"]
    assert not offenders
