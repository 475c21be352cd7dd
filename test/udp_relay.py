"""A lossy, reordering loopback UDP relay between a MAVLink link and px4_sim (tests only).

``LossyRelay(target_port, drop=0.1, reorder=0.1, seed=1)`` binds a free loopback port
(``.port``): whatever arrives from anyone other than the target is forwarded to
``127.0.0.1:target_port``, whatever the target sends back goes to the last other sender.
Each datagram, in each direction, is dropped with probability ``drop`` or held back and sent
after the next one (swapped) with probability ``reorder``; numpy's seeded generator decides, so
a run is repeatable for a given order of arrival. Counters: ``forwarded``, ``dropped``,
``reordered``. A thread runs it; :meth:`close` stops it.
"""

import select
import socket
import threading

import numpy as np


class LossyRelay:
    """See the module docstring."""

    def __init__(self, target_port, drop=0.0, reorder=0.0, seed=1):
        self.target = ('127.0.0.1', int(target_port))
        self.drop, self.reorder = float(drop), float(reorder)
        self.rng = np.random.default_rng(seed)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(('127.0.0.1', 0))
        self.port = self.sock.getsockname()[1]
        self.peer = None
        self.held = {}  # direction -> datagram waiting for the next one
        self.forwarded = self.dropped = self.reordered = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _send(self, data, address, direction):
        roll = self.rng.random()
        if roll < self.drop:
            self.dropped += 1
            return
        held = self.held.pop(direction, None)
        if held is None and roll < self.drop + self.reorder:
            self.held[direction] = data  # goes out after the next datagram
            self.reordered += 1
            return
        self.sock.sendto(data, address)
        self.forwarded += 1
        if held is not None:
            self.sock.sendto(held, address)
            self.forwarded += 1

    def _run(self):
        while not self._stop.is_set():
            ready, _, _ = select.select([self.sock], [], [], 0.05)
            if not ready:
                continue
            try:
                data, source = self.sock.recvfrom(65536)
            except OSError:
                continue
            if source == self.target:
                if self.peer is not None:
                    self._send(data, self.peer, 'back')
            else:
                self.peer = source
                self._send(data, self.target, 'forth')

    def close(self):
        """Stop the thread and close the socket."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()
