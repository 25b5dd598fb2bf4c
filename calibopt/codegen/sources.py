"""The C sources calibopt compiles around CasADi's generated code, kept as ``.c`` files under ``codegen/c/`` (package
data): the simulators' and the estimator's drivers (``str.format`` templates) and the Kalman filter. Read once;
rendered, hashed and cached by :mod:`calibopt.codegen.cache` as before (the text is the same, so is every cache
key)."""

from __future__ import annotations

import functools
from importlib import resources


@functools.cache
def c_source(name: str) -> str:
    """The text of ``codegen/c/<name>``."""
    return resources.files("calibopt.codegen").joinpath("c", name).read_text(encoding="utf-8")
