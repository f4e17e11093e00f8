"""MAVLink 2 signing key files: only a ground station holding the vehicle's key may command it.

Key file format: the 32-byte secret written as 64 hexadecimal digits on one line (surrounding
whitespace and a trailing newline are ignored; nothing else may be in the file). Make one with
``openssl rand -hex 32 > rover.key`` (``chmod 600`` it) and give the same secret to the autopilot.
To use the key MAVProxy derived from a passphrase (``signing setup PASSPHRASE``, which is SHA-256 of
the passphrase), write its hex digest: ``printf %s PASSPHRASE | sha256sum | cut -c1-64 > rover.key``.
Hex was chosen over raw bytes so the file can be checked and copied as text without ambiguity.
"""

from __future__ import annotations

import string
from pathlib import Path

KEY_BYTES = 32


class SigningKeyError(ValueError):
    """The signing key file is missing or not 64 hexadecimal digits."""


def parse_signing_key(text: str, source: str = "signing key") -> bytes:
    """The 32-byte secret from its 64-hex-digit text form."""
    digits = text.strip()
    if len(digits) != 2 * KEY_BYTES or any(c not in string.hexdigits for c in digits):
        raise SigningKeyError(
            f"{source} must hold the 32-byte secret as 64 hexadecimal digits "
            f"(got {len(digits)} characters); make one with: openssl rand -hex 32"
        )
    return bytes.fromhex(digits)


def load_signing_key(path: str | Path) -> bytes:
    """Read a key file (format in the module docstring)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="ascii")
    except FileNotFoundError:
        raise SigningKeyError(f"signing key file {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as err:
        raise SigningKeyError(f"signing key file {path} cannot be read as text: {err}") from None
    return parse_signing_key(text, source=f"signing key file {path}")
