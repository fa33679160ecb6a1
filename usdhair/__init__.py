"""usdhair: dynamic hair interpolation for USD.

Importing the package registers its codeless schema plugin before anything else
builds USD's schema registry.
"""

from . import plugin

plugin.register()

from . import validation  # noqa: E402  registers the validators' code (plugInfo.json declares them)

validation.register()

from .errors import UsdHairError  # noqa: E402
from .resolver import Report, resolve  # noqa: E402

__version__ = "0.1.0"
__all__ = ["UsdHairError", "Report", "resolve", "__version__"]
