"""The names of a flight's phases, as ``flight/state`` carries them (docs/flight.md)."""

PHASES = ('disarmed', 'armed', 'takeoff', 'hold', 'mission', 'landing', 'landed')
#: Phases in which the controller flies (the NMPC runs); in the others it sends the idle stream.
FLYING_PHASES = frozenset(('takeoff', 'hold', 'mission', 'landing'))
#: Phases on the floor: the controller's idle stream (thrust at its lower bound, zero rates).
IDLE_PHASES = frozenset(PHASES) - FLYING_PHASES


def check_phase(name):
    """``name`` if it is one of :data:`PHASES`, else ValueError listing them."""
    if name not in PHASES:
        raise ValueError(f'unknown flight phase {name!r}; phases: {list(PHASES)}')
    return name
