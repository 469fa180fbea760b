"""The optional extras (the adapters', ONNX export, TensorBoard), named in one line when one is missing."""
from __future__ import annotations


def hint(extra: str, what: str) -> str:
    """How to install an extra: from PyPI, or from a checkout."""
    return f"{what} needs the {extra} extra: pip install 'jaxnav[{extra}]' (from a checkout: pip install -e '.[{extra}]')"


def missing(extra: str, what: str, error: ModuleNotFoundError) -> ModuleNotFoundError:
    """A ModuleNotFoundError whose one line names the module that is missing and the extra that brings it."""
    return ModuleNotFoundError(f"{hint(extra, what)}; {error.name} is not installed", name=error.name)
