"""Fuzzing the codec: every malformed payload is rejected with MessageError, never another
exception, for every message type; valid messages still round-trip; stale and future stamps
are caught by ``check_stamp``."""

from __future__ import annotations

from collections import Counter

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.fuzz_payloads import (
    FuzzCase,
    kinds,
    malformed_payloads,
    stamped_payloads,
    valid_message,
)
from common.messages import MESSAGE_TYPES, MessageError, check_stamp, decode, decode_any, encode

N_MALFORMED = 1000
BATCH = 20  # payloads per hypothesis example: the engine's overhead is per example
CLASSES = sorted(MESSAGE_TYPES.values(), key=lambda c: c.TYPE)
FUZZ = settings(
    max_examples=N_MALFORMED // BATCH,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.TYPE)
def test_malformed_payloads_are_rejected(cls):
    seen: Counter[str] = Counter()

    @FUZZ
    @given(cases=st.lists(malformed_payloads(cls), min_size=BATCH, max_size=BATCH))
    def run(cases: list[FuzzCase]) -> None:
        for case in cases:
            seen[case.kind] += 1
            for dec in (lambda p: decode(cls, p), decode_any):
                try:
                    msg = dec(case.payload)
                except MessageError:
                    continue
                pytest.fail(f"{case.kind} payload accepted as {msg!r}: {case.payload[:200]!r}")

    run()
    assert sum(seen.values()) >= N_MALFORMED
    assert set(seen) == kinds(cls), f"kinds never generated: {kinds(cls) - set(seen)}"


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.TYPE)
def test_valid_messages_round_trip(cls):
    msg = valid_message(cls)
    data = encode(msg)
    back = decode(cls, data)
    assert type(back) is cls and encode(back) == data
    assert encode(decode_any(data)) == data


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.TYPE)
def test_stale_and_future_stamps_are_caught_by_check_stamp(cls):
    now, max_age_s, max_future_s = 1000.0, 1.0, 0.5

    @settings(max_examples=50, deadline=None, database=None)
    @given(case=stamped_payloads(cls, now, max_age_s, max_future_s))
    def run(case: tuple[bytes, float]) -> None:
        payload, stamp = case
        msg = decode(cls, payload)
        assert msg.stamp == stamp
        with pytest.raises(MessageError) as err:
            check_stamp(msg, now, max_age_s, max_future_s)
        assert err.value.reason == ("stale" if stamp < now else "future")

    run()


@given(stamp=st.floats(0.0, 1e9, allow_nan=False))
@settings(max_examples=50, deadline=None, database=None)
def test_fresh_stamps_pass(stamp):
    msg = valid_message(MESSAGE_TYPES["clock"]).model_copy(update={"stamp": stamp})
    back = decode(type(msg), encode(msg))
    check_stamp(back, now=stamp, max_age_s=1.0)
