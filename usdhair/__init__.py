"""usdhair: dynamic hair interpolation for USD.

Importing the package makes USD find its codeless schema plugin before anything
builds USD's schema registry (``plugin.register``), without loading USD itself:
import usdhair first, then pxr. The validators' code (``validation.register``) is
registered as soon as ``pxr.UsdValidation`` is loaded, so a validation run by the
keyword ``usdhair`` finds it however the process got there. ``resolve`` and
``Report`` import the resolver on first use.
"""

import importlib.machinery
import sys

from . import plugin

plugin.register()

from .errors import UsdHairError  # noqa: E402

__version__ = "0.1.0"
__all__ = ["UsdHairError", "Report", "resolve", "__version__"]


def __getattr__(name):
    if name in ("resolve", "Report"):
        from . import resolver

        return getattr(resolver, name)
    raise AttributeError(f"module 'usdhair' has no attribute {name!r}")


def _register_validators():
    from . import validation  # noqa: F401  its import registers the validators (also when it is the importer)


class _ThenRegisterValidators:
    """pxr.UsdValidation's own loader, then the usdhair validators' registration."""

    def __init__(self, loader):
        self.loader = loader

    def create_module(self, spec):
        return self.loader.create_module(spec)

    def exec_module(self, module):
        self.loader.exec_module(module)
        _register_validators()


class _OnUsdValidation:
    """Finds pxr.UsdValidation as usual (once), wrapping its loader in _ThenRegisterValidators."""

    def find_spec(self, name, path=None, target=None):
        if name != "pxr.UsdValidation":
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is not None and spec.loader is not None:
            spec.loader = _ThenRegisterValidators(spec.loader)
        return spec


if "pxr.UsdValidation" in sys.modules:
    # USD imports this package to load a declared validator (plugInfo.json's python plugin
    # "usdhair"), or the caller loaded UsdValidation first: register their code now.
    _register_validators()
else:
    sys.meta_path.insert(0, _OnUsdValidation())
