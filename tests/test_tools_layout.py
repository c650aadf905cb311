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


def _public_names(module: str):
    """The names ``module``'s public API offers: its own ``__all__`` for the package root and a
    root module (``flow2stereo_tf.storage``), else the ``__all__`` of the package that holds it
    (``flow2stereo_tf.training.stage2`` for ``flow2stereo_tf.training.stage2.targets``)."""
    import importlib
    mod = importlib.import_module(module)
    if module == "flow2stereo_tf" or module.count(".") == 1 and not hasattr(mod, "__path__"):
        names = set(mod.__all__)
        if module == "flow2stereo_tf":  # the root modules are public parts
            names |= {n[:-3] for n in os.listdir(os.path.dirname(mod.__file__))
                      if n.endswith(".py") and n != "__init__.py"}
        return names
    package = module if hasattr(mod, "__path__") else module.rpartition(".")[0]
    return set(importlib.import_module(package).__all__)


def test_tools_import_only_the_public_api():
    """Every name a tool imports from the package is in the ``__all__`` of its package (or of
    the root module it comes from); the list is docs/architecture.md's "Public API"."""
    offenders = []
    for path, tree in _modules().items():
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "flow2stereo_tf":
                public = _public_names(node.module)
                offenders += [f"{path}: {node.module}.{a.name}" for a in node.names if a.name not in public]
            elif isinstance(node, ast.Import):
                for a in node.names:
                    parent, _, name = a.name.rpartition(".")
                    if a.name.split(".")[0] == "flow2stereo_tf" and parent and name not in _public_names(parent):
                        offenders.append(f"{path}: import {a.name}")
    assert not offenders, "tools import names outside the public API:\n" + "\n".join(offenders)


def _scripts():
    """The dotted names of the scripts under tools/ (modules with a ``__main__`` block; the
    harness tools/lab is imported, and its ``__main__`` blocks are child processes of a script)."""
    out = []
    for path, tree in _modules().items():
        if not path.startswith(os.path.join("tools", "lab")) and any(isinstance(n, ast.If) and "__main__" in ast.dump(n.test) for n in tree.body):
            out.append(path[:-3].replace(os.sep, "."))
    return sorted(out)


_HELP_RUNNER = """
import contextlib, io, json, runpy, sys
failed = {}
for name in sys.argv[1:]:
    sys.argv = [name, "--help"]
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            runpy.run_module(name, run_name="__main__", alter_sys=True)
        failed[name] = "did not exit after --help"
    except SystemExit as e:
        if e.code not in (0, None) or "usage:" not in out.getvalue():
            failed[name] = f"exit {e.code}: {out.getvalue()[-300:]}"
    except Exception as e:
        failed[name] = f"{type(e).__name__}: {e}"
print(json.dumps(failed))
"""


def test_every_script_answers_help_as_python_m():
    """Every script runs as ``python -m tools...`` from the root and prints its usage
    (one process for all of them: TensorFlow is imported once)."""
    import json
    import subprocess
    import sys
    scripts = _scripts()
    assert "tools.reproduce_ablation" in scripts and "tools.dev.fill_experiment_tables" in scripts
    out = subprocess.run([sys.executable, "-c", _HELP_RUNNER, *scripts], capture_output=True, text=True,
                         cwd=ROOT, env={**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3"}, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout.strip().splitlines()[-1]) == {}


def test_every_usage_line_says_python_m():
    """A usage line in a script's docstring names it as ``python -m tools...`` (``python
    tools/x.py`` fails: the harness is imported as the package ``tools``)."""
    offenders = []
    for path, tree in _modules().items():
        doc = ast.get_docstring(tree) or ""
        offenders += [f"{path}: {line.strip()}" for line in doc.splitlines()
                      if line.strip().startswith(("python tools", "python3 tools"))]
    assert not offenders
