"""MAVLink 2 signing keys: one loader for the companion (link.py) and the SITL.

A key file holds the 32-byte secret key as 64 hexadecimal characters (surrounding whitespace and
a trailing newline are allowed; nothing else). Generate one with::

    python -c "import secrets; print(secrets.token_hex(32))" > mavlink.key

and give the same file to both ends (``link.signing_key_file``).
"""
from __future__ import annotations

import string
from pathlib import Path

from ..errors import LinkError

KEY_BYTES = 32
_HEX = set(string.hexdigits)


class SigningKeyError(LinkError):
    """The signing key file is missing, unreadable or not 64 hexadecimal characters."""


def load_signing_key(path: str | Path) -> bytes:
    """Read a signing key file (64 hex characters) and return the 32-byte key.

    Errors (SigningKeyError, a LinkError) name the file and what is wrong with it.
    """
    p = Path(path).expanduser()
    try:
        text = p.read_text(encoding="ascii").strip()
    except FileNotFoundError:
        raise SigningKeyError(
            f"signing key file {str(p)!r} not found; create one with "
            f"`python -c \"import secrets; print(secrets.token_hex(32))\" > {p}` "
            f"or set link.signing_key_file = \"\" to disable signing") from None
    except UnicodeDecodeError:
        raise SigningKeyError(
            f"signing key file {str(p)!r} is not ASCII text; it must hold 64 hex characters") from None
    except OSError as exc:
        raise SigningKeyError(f"signing key file {str(p)!r} cannot be read: {exc.strerror}") from None
    if len(text) != 2 * KEY_BYTES:
        raise SigningKeyError(
            f"signing key file {str(p)!r} holds {len(text)} characters; it must hold exactly "
            f"{2 * KEY_BYTES} hex characters (a {KEY_BYTES}-byte key)")
    bad = sorted(set(text) - _HEX)
    if bad:
        raise SigningKeyError(
            f"signing key file {str(p)!r} contains non-hex characters {''.join(bad)!r}; "
            f"it must hold exactly {2 * KEY_BYTES} hex characters")
    return bytes.fromhex(text)
