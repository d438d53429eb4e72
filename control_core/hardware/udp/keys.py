"""The shared key of the I/O link: from the environment, the configuration or a key file."""
from __future__ import annotations

import os
import secrets
import stat
from pathlib import Path

from ...errors import ConfigError
from . import protocol
__all__ = ["KEY_ENV", "DEFAULT_KEY_FILE", "read_key_file", "key_file_path", "link_key", "create_key_file"]

KEY_ENV = "STEWART_IO_KEY"
DEFAULT_KEY_FILE = "~/.config/stewart-console/io.key"


def read_key_file(path: str | os.PathLike) -> bytes:
    """The key in a file (text, surrounding whitespace stripped). ConfigError when the file is
    missing, empty, too short, or readable or writable by anyone but its owner. The message
    names the file, never the key."""
    p = Path(path).expanduser()
    try:
        st = p.stat()
        text = p.read_text()
    except FileNotFoundError:
        raise ConfigError(f"I/O link key file {p} does not exist") from None
    except OSError as exc:
        raise ConfigError(f"I/O link key file {p} cannot be read: {exc.strerror}") from None
    if os.name == "posix" and st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(f"I/O link key file {p} is accessible by other users "
                          f"(mode {stat.S_IMODE(st.st_mode):04o}): chmod 600 {p}")
    key = text.strip().encode()
    if len(key) < protocol.MIN_KEY_BYTES:
        raise ConfigError(f"I/O link key file {p} holds {len(key)} bytes; at least "
                          f"{protocol.MIN_KEY_BYTES} are needed")
    return key


def key_file_path(cfg) -> Path:
    """The key file of the configuration: ``hardware.udp.key_file`` or the default."""
    return Path(cfg.hardware.udp.key_file or DEFAULT_KEY_FILE).expanduser()


def link_key(cfg, environ=None) -> bytes:
    """The shared key of the I/O link: the environment variable STEWART_IO_KEY, else
    ``hardware.udp.key``, else the file ``hardware.udp.key_file`` (default
    ~/.config/stewart-console/io.key). ConfigError when none is set or the one found is unusable."""
    env = os.environ if environ is None else environ
    value = env.get(KEY_ENV, "")
    if value:
        key = value.encode()
        if len(key) < protocol.MIN_KEY_BYTES:
            raise ConfigError(f"{KEY_ENV} holds {len(key)} bytes; at least {protocol.MIN_KEY_BYTES} are needed")
        return key
    if cfg.hardware.udp.key is not None:
        return cfg.hardware.udp.key.get_secret_value().encode()
    path = key_file_path(cfg)
    if cfg.hardware.udp.key_file is None and not path.exists():
        raise ConfigError(f"no I/O link key: set {KEY_ENV}, [hardware.udp] key or key_file, or create "
                          f"{path} (mode 0600; `stewart-console emulator` creates one for the emulator)")
    return read_key_file(path)


def create_key_file(path: str | os.PathLike) -> Path:
    """Write a new random key (64 hex digits) to ``path``, readable by its owner only (0600; the
    directory is created 0700). Refuses to overwrite (FileExistsError). Returns the path."""
    p = Path(path).expanduser()
    p.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(32) + "\n")
    return p
