"""The hardware driver over UDP: the platform's I/O unit protocol (``docs/PROTOCOL.md``).

One part per responsibility: the driver with its session and handshake (``driver.py``), the
shared key (``keys.py``), the socket (``transport.py``), the commands sent and the faults the
unit's acknowledgements reveal (``sequencing.py``), the link's counters and delay baseline
(``stats.py``). The frames themselves are ``control_core.hardware.udp.protocol``.
"""
from .driver import UdpHardwareDriver
from .keys import DEFAULT_KEY_FILE, KEY_ENV, create_key_file, key_file_path, link_key, read_key_file
from .transport import parse_udp_url

__all__ = ["KEY_ENV", "DEFAULT_KEY_FILE", "read_key_file", "key_file_path", "link_key", "create_key_file",
           "parse_udp_url", "UdpHardwareDriver"]
