"""Registration of the codeless usdhair schema plugin (USD edge).

usd-core builds its schema registry once; a codeless plugin registered after
that is silently ignored. ``usdhair/__init__.py`` therefore calls
:func:`register` first thing on import. For usdview and DCCs, set
``PXR_PLUGINPATH_NAME`` to :data:`PLUGIN_DIR` instead.
"""

from __future__ import annotations

from pathlib import Path

from pxr import Plug

#: Directory holding the generated ``plugInfo.json`` and ``generatedSchema.usda``.
PLUGIN_DIR = Path(__file__).resolve().parent / "plugin"

_registered = False


def register() -> None:
    """Register the usdhair plugin with USD's plugin registry (idempotent)."""
    global _registered
    if _registered:
        return
    Plug.Registry().RegisterPlugins(str(PLUGIN_DIR))
    _registered = True
