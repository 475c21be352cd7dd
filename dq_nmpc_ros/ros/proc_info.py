"""What /proc says about live processes (Linux), for stopping a process group cleanly.

- :func:`group_pids`: the live (not zombie) members of a process group;
- :func:`owned_shm_segments`: the Fast DDS shared-memory files a process owns, to remove
  after it was killed (a clean exit removes them itself).

Both return empty results, never raise, for processes that are gone.
"""

import os
from pathlib import Path

_SHM_DIR = Path('/dev/shm')


def owned_shm_segments(pid):
    """Fast DDS shared-memory files that process ``pid`` owns (``/dev/shm`` paths).

    A Fast DDS participant holds the lock files ``fastrtps_<id>_el`` of its own segment and
    ``fastrtps_port<N>_el`` of its listening ports open; peers' segments are only mapped.
    Returned: its segments with their lock files, and its port lock files (a clean exit
    removes those and keeps the port files themselves, which later participants reuse).
    """
    owned = set()
    try:
        fds = list(Path(f'/proc/{pid}/fd').iterdir())
    except OSError:
        return owned
    for fd in fds:
        try:
            target = Path(os.readlink(fd))
        except OSError:
            continue
        if target.parent == _SHM_DIR and target.name.startswith('fastrtps_') and \
                target.name.endswith('_el'):
            owned.add(target)
            if not target.name.startswith('fastrtps_port'):
                owned.add(target.with_name(target.name[:-len('_el')]))
    return owned


def group_pids(pgid):
    """PIDs of the live members of process group ``pgid`` (from /proc)."""
    pids = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / 'stat').read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(')') + 2:].split()
        if fields[0] != 'Z' and int(fields[2]) == pgid:
            pids.append(int(entry.name))
    return pids
