"""The one error of the map layer."""


class MapError(ValueError):
    """A map file or array that jaxnav cannot use; the message names the file and the reason."""
