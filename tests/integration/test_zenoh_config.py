"""The shared Zenoh flags build configs that really connect over loopback, multicast off."""

from __future__ import annotations

import argparse
import threading

import zenoh

from common.zenoh_config import add_zenoh_args, free_tcp_port, settings_from_args


def test_flags_to_sessions_on_loopback():
    port = free_tcp_port()
    parser = argparse.ArgumentParser()
    add_zenoh_args(parser)
    a = settings_from_args(
        parser.parse_args(["-l", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting"])
    )
    b = settings_from_args(
        parser.parse_args(
            ["-e", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting", "--no-shared-memory"]
        )
    )
    assert not a.multicast_scouting and "--no-multicast-scouting" in b.to_args()
    # Shared memory: Zenoh's default, off by the flag; the flag survives the child's argv.
    assert a.shared_memory and not b.shared_memory
    assert settings_from_args(parser.parse_args(b.to_args())) == b
    assert '"enabled":false' in b.to_config().get_json("transport/shared_memory").replace(" ", "")
    assert '"enabled":true' in a.to_config().get_json("transport/shared_memory").replace(" ", "")
    got = threading.Event()
    with zenoh.open(a.to_config()) as sa, zenoh.open(b.to_config()) as sb:
        sa.declare_subscriber("comanip/test/x", lambda s: got.set())
        pub = sb.declare_publisher("comanip/test/x")
        for _ in range(50):
            pub.put(b"1")
            if got.wait(0.1):
                break
        assert got.is_set()
