"""The NFQUEUE delay line's netlink encoding and decoding (no kernel, no root)."""

from __future__ import annotations

import socket
import struct

import pytest

from lab.link_emulator import (
    NFNL_SUBSYS_QUEUE,
    NFQA_PACKET_HDR,
    NFQA_VERDICT_HDR,
    NFQNL_MSG_PACKET,
    NFQNL_MSG_VERDICT,
    NLMSG_ERROR,
    _attr,
    _message,
    _packet_ids,
)


def _packet(packet_id: int, queue: int = 7, extra: bytes = b"") -> bytes:
    """A kernel NFQNL_MSG_PACKET: nlmsghdr, nfgenmsg, another attribute, then the packet header."""
    hdr = _attr(NFQA_PACKET_HDR | 0x8000, struct.pack("!IHB", packet_id, 0x0800, 3))
    body = struct.pack("=BBH", socket.AF_INET, 0, socket.htons(queue)) + extra + hdr
    return (
        struct.pack("=IHHII", 16 + len(body), (NFNL_SUBSYS_QUEUE << 8) | NFQNL_MSG_PACKET, 0, 0, 0)
        + body
    )


def test_attributes_are_padded_to_four_bytes() -> None:
    a = _attr(2, b"\x01\x02\x03\x04\x05")
    assert len(a) == 12 and struct.unpack_from("=HH", a) == (9, 2)


def test_a_verdict_message_carries_queue_verdict_and_id() -> None:
    msg = _message(NFQNL_MSG_VERDICT, 7, _attr(NFQA_VERDICT_HDR, struct.pack("!II", 1, 42)), seq=5)
    length, mtype, _flags, seq, _pid = struct.unpack_from("=IHHII", msg)
    assert length == len(msg) and mtype == (NFNL_SUBSYS_QUEUE << 8) | NFQNL_MSG_VERDICT and seq == 5
    assert struct.unpack_from("!H", msg, 18)[0] == 7
    assert struct.unpack_from("!II", msg, 24) == (1, 42)


def test_packet_ids_are_read_from_every_message_of_a_datagram() -> None:
    other = _attr(9, b"\x00" * 6)  # an attribute before the header is skipped
    data = _packet(17) + _packet(18, extra=other) + _packet(2**32 - 1)
    assert _packet_ids(data) == [17, 18, 2**32 - 1]
    assert _packet_ids(b"") == [] and _packet_ids(data[:10]) == []


def test_a_netlink_error_is_raised_and_an_ack_is_not() -> None:
    def err(code: int) -> bytes:
        return (
            struct.pack("=IHHII", 36, NLMSG_ERROR, 0, 1, 0) + struct.pack("=i", code) + b"\x00" * 16
        )

    assert _packet_ids(err(0)) == []
    with pytest.raises(OSError):
        _packet_ids(err(-1))
