"""msgpack payloads: the one encoding of events, commands and replies on the bus."""

from __future__ import annotations

from typing import Any

import msgpack

from bus.errors import FleetError

DEFAULT_MAX_BYTES = 1 << 20


def pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def unpack(data: bytes, max_bytes: int = DEFAULT_MAX_BYTES) -> Any:
    """Decodes one msgpack object; refuses over-size, undecodable or trailing bytes."""
    if len(data) > max_bytes:
        raise FleetError(
            "too_large", f"payload of {len(data)} bytes is over the limit of {max_bytes}; send less"
        )
    try:
        return msgpack.unpackb(data, raw=False, strict_map_key=True)
    except (ValueError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as e:
        raise FleetError("undecodable", f"payload is not one msgpack object ({e}); encode it with msgpack") from e
