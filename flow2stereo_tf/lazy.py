"""Public names of a package, imported on first use.

A package ``__init__`` lists the names it offers and the module that defines each::

    __all__, __getattr__, __dir__ = public_names(__name__, {"loop": ("train",)})

``from flow2stereo_tf.training import train`` then imports ``training.loop`` only when it is
asked for, so that importing a package stays cheap (``flow2stereo --help`` imports no
TensorFlow), and ``__all__`` is the package's public API: what tools/ may import
(tests/test_tools_layout.py) and docs/architecture.md lists.  Modules of the package itself
import a name from the module that defines it, never through such a table.
"""
from __future__ import annotations

import importlib
from typing import Callable, List, Mapping, Sequence, Tuple


def public_names(package: str, table: Mapping[str, Sequence[str]],
                 modules: Sequence[str] = ()) -> Tuple[List[str], Callable, Callable]:
    """(``__all__``, ``__getattr__``, ``__dir__``) of ``package``.

    Args:
      package: the package's ``__name__``.
      table: {module name relative to the package: the public names it defines}.
      modules: sub-modules that are public as a whole (``from package import module``).
    """
    where = {name: f"{package}.{module}" for module, names in table.items() for name in names}

    def __getattr__(name: str):
        if name in where:
            return getattr(importlib.import_module(where[name]), name)
        if name in modules:
            return importlib.import_module(f"{package}.{name}")
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> List[str]:
        return sorted(set(importlib.import_module(package).__dict__) | set(where) | set(modules))

    return sorted(where) + sorted(modules), __getattr__, __dir__
