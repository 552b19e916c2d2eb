"""Package attributes imported on first use (PEP 562), so that ``seqpgm --help`` and the data
tools do not pay for torch, gymnasium or pandas."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def lazy_attributes(
    package: str, where: Mapping[str, str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``__getattr__`` and ``__dir__`` for ``package`` that import ``where[name]`` on first use.

    Parameters
    ----------
    package
        The package's ``__name__``.
    where
        Public name → the module that defines it.
    """
    namespace = importlib.import_module(package).__dict__

    def get_attribute(name: str) -> Any:
        if name not in where:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(where[name]), name)
        namespace[name] = value  # later look-ups skip this function
        return value

    def list_attributes() -> list[str]:
        return sorted(set(namespace) | set(where))

    return get_attribute, list_attributes
