"""MAVLink 2 transport on pymavlink: our URLs, opening a port, reading every pending message.

Importing this module selects MAVLink 2 (``MAVLINK20=1``) and the ``common`` dialect in
pymavlink's ``mavutil``; that choice is process-wide in pymavlink, so every module of the
package that needs pymavlink imports ``mavlink2`` / ``mavutil`` from here.
"""

import os

os.environ['MAVLINK20'] = '1'

from pymavlink import mavutil  # noqa: E402  (needs MAVLINK20 set first)
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from dq_nmpc_ros.mavlink.config import URL_SCHEMES  # noqa: E402

DIALECT = 'common'


def connection_string(url):
    """Our URL -> (pymavlink device string, extra mavlink_connection keyword arguments).

    ``serial:/dev/ttyACM0:921600`` -> ``('/dev/ttyACM0', {'baud': 921600})``;
    ``udpin:H:P``, ``udpout:H:P`` and ``tcp:H:P`` pass through. Raises
    ValueError for any other scheme or a malformed address.
    """
    if not isinstance(url, str) or ':' not in url:
        raise ValueError(f'MAVLink url must look like scheme:address, got {url!r}')
    scheme, rest = url.split(':', 1)
    if scheme not in URL_SCHEMES:
        raise ValueError(f'MAVLink url scheme must be one of {URL_SCHEMES}, got {url!r}')
    if scheme == 'serial':
        device, sep, baud = rest.rpartition(':')
        if not sep or not device or not baud.isdigit() or int(baud) <= 0:
            raise ValueError(f'serial url must be serial:DEVICE:BAUD, got {url!r}')
        return device, {'baud': int(baud)}
    host, sep, port = rest.rpartition(':')
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f'{scheme} url must be {scheme}:HOST:PORT, got {url!r}')
    if scheme == 'tcp':
        return url, {'retries': 1, 'reconnect_delay': 0.2}
    return url, {}


def open_connection(url, source_system, source_component):
    """Open a MAVLink 2 ``common``-dialect pymavlink connection for ``url``.

    Raises ValueError for a bad URL and OSError if the port cannot be opened
    (RuntimeError for a serial URL without pyserial installed).
    """
    device, kwargs = connection_string(url)
    try:
        conn = mavutil.mavlink_connection(device, source_system=source_system,
                                          source_component=source_component,
                                          dialect=DIALECT, **kwargs)
    except ModuleNotFoundError as error:
        raise RuntimeError(f'cannot open {url!r}: {error} (pip install pyserial)') from error
    conn.robust_parsing = True
    conn.mav.robust_parsing = True
    return conn



def read_messages(conn, max_reads=1000):
    """Read all pending bytes of a pymavlink connection -> list of parsed messages.

    Includes ``BAD_DATA`` messages for malformed bytes (robust parsing). On UDP
    a frame never spans datagrams, so bytes left over at the end of a datagram
    are dropped as one ``BAD_DATA`` instead of swallowing the next datagram.
    Raises nothing for bad input; OSError from the port propagates.
    """
    messages = []
    datagrams = isinstance(conn, mavutil.mavudp)
    for _ in range(max_reads):
        data = conn.recv() if datagrams else conn.recv(4096)
        if not data:
            break
        messages.extend(conn.mav.parse_buffer(data) or [])
        if datagrams:
            messages.extend(conn.mav.parse_buffer(b'') or [])
            leftover = _reset_parser(conn.mav)
            if leftover:
                messages.append(mavlink2.MAVLink_bad_data(leftover, 'truncated datagram'))
    if not datagrams:
        messages.extend(conn.mav.parse_buffer(b'') or [])
    return messages


def _reset_parser(mav):
    """Drop a MAVLink parser's partial frame; return the dropped bytes."""
    leftover = bytes(mav.buf[mav.buf_index:])
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
    return leftover
