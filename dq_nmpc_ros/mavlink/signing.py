"""MAVLink 2 message signing: the key file format and the refuse-unsigned policy."""

from pathlib import Path


def load_signing_key(path):
    """Read a MAVLink 2 signing key file: 32 raw bytes or 64 hex characters -> bytes (32,)."""
    data = Path(path).read_bytes() if Path(path).is_file() else None
    if data is None:
        raise ValueError(f'signing key file not found: {path!r}')
    if len(data) == 32:
        return data
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode('ascii'))
        except (UnicodeDecodeError, ValueError):
            pass
    raise ValueError(f'signing key file {path!r} must hold 32 raw bytes or 64 hex characters, '
                     f'got {len(data)} bytes')


def refuse_unsigned(mav, msg_id):
    """``allow_unsigned_callback`` that refuses every unsigned (or badly signed) message."""
    return False
