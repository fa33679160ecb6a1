"""Registration of the codeless usdhair schema plugin (USD edge), without importing USD.

usd-core builds its plugin and schema registries once; a codeless plugin registered
after that is silently ignored. ``usdhair/__init__.py`` therefore calls :func:`register`
first thing on import, before any usdhair module (or the caller) touches USD, and does
it without loading USD itself (``usdhair --help`` and ``plugin-path`` stay fast): when
pxr is not loaded yet, :data:`PLUGIN_DIR` is added to ``PXR_PLUGINPATH_NAME``, which USD
reads when it first builds its plugin registry; when pxr is loaded already, the folder
is registered with ``Plug.Registry().RegisterPlugins``. For usdview and DCCs, set
``PXR_PLUGINPATH_NAME`` to :data:`PLUGIN_DIR` yourself.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

#: Directory holding the generated ``plugInfo.json`` and ``generatedSchema.usda``.
PLUGIN_DIR = Path(__file__).resolve().parent / "plugin"

ENV = "PXR_PLUGINPATH_NAME"

_registered = False


def register() -> None:
    """Make USD find the usdhair plugin, whether or not pxr is loaded yet (idempotent, cheap)."""
    global _registered
    if _registered:
        return
    if "pxr" in sys.modules:  # USD may have built its registry already: register with it directly
        from pxr import Plug

        Plug.Registry().RegisterPlugins(str(PLUGIN_DIR))
    else:
        paths = [p for p in os.environ.get(ENV, "").split(os.pathsep) if p]
        if str(PLUGIN_DIR) not in paths:
            os.environ[ENV] = os.pathsep.join([*paths, str(PLUGIN_DIR)])
    _registered = True
