"""The flight's exceptions."""

class FlightError(Exception):
    """The flight could not be flown (a node did not come up, died, or a call failed)."""


class Interrupted(Exception):
    """SIGINT or SIGTERM arrived."""
