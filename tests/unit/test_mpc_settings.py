"""MPC settings: defaults from the issue, validation, units."""

from __future__ import annotations

import pydantic
import pytest

from agents.mpc import MpcSettings


def test_defaults_are_a_2_s_horizon_with_40_nodes() -> None:
    s = MpcSettings()
    assert (s.horizon_s, s.nodes, s.iterations_per_step) == (2.0, 40, 1)
    assert s.dt_s == pytest.approx(0.05)


def test_invalid_settings_are_rejected() -> None:
    with pytest.raises(pydantic.ValidationError, match="below 1 ms"):
        MpcSettings(horizon_s=0.1, nodes=200)
    with pytest.raises(pydantic.ValidationError):
        MpcSettings(nodes=1)
    with pytest.raises(pydantic.ValidationError):
        MpcSettings(horizon_s=2.0, unknown=1)  # type: ignore[call-arg]
    with pytest.raises(pydantic.ValidationError):
        MpcSettings().horizon_s = 3.0  # type: ignore[misc]
