"""Optional extras: a command that needs a missing one says which to install, in one line.

>>> require("json", "a doctest").__name__
'json'
"""
from __future__ import annotations

import importlib

from emfac.errors import MissingExtra

# the pyproject.toml extra that brings each optional top-level module
EXTRAS = {"onnx": "deploy", "onnxruntime": "deploy", "plotly": "deploy", "ray": "ray",
          "mpe2": "envs", "vmas": "envs", "rliable": "stats"}


def require(module: str, purpose: str):
    """``import module``, or :class:`MissingExtra` naming the extra that installs it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        top = module.split(".")[0]
        extra = EXTRAS.get(top)
        how = f"pip install -e '.[{extra}]'" if extra else f"pip install {top}"
        raise MissingExtra(f"{purpose} needs {top!r}, which is not installed: {how}") from None
