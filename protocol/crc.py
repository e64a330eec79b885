"""Checksums shared by the wire formats.

Public API::

    crc16_ccitt_false(data, initial=0xFFFF) -> int

CRC-16/CCITT-FALSE: polynomial 0x1021, initial value 0xFFFF, input and output not reflected,
no final XOR; check value 0x29B1 for the ASCII bytes "123456789". ``binascii.crc_hqx`` computes
exactly this polynomial and bit order (in C), given the initial value.
"""

from __future__ import annotations

import binascii

__all__ = ["crc16_ccitt_false"]


def crc16_ccitt_false(data: bytes | bytearray | memoryview, initial: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE of ``data``; pass a previous result as ``initial`` to continue."""
    return binascii.crc_hqx(data, initial & 0xFFFF)
