"""The one exception type for errors a user can cause."""


class UsdHairError(Exception):
    """Bad input or environment: the message names the prim/property and what to do."""
