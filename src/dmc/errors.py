"""The one error type users see. The CLI prints it on one line and exits 2."""


class DmcError(Exception):
    """A user-facing error: bad input, a missing file, an unknown name."""
