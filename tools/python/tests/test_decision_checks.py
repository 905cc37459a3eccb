"""PlanDecision.validate mirrors the Rust checks (a received decision is a validated copy), and a
Decision says whether it carries setpoints at all."""

from __future__ import annotations

import math

import pytest

import weaver_client as wc
from test_numpy_api import _decision_message


def _set_advantage_nan(m: wc.PlanDecision) -> None:
    m.advantages[2] = math.nan  # evaluated_candidates is 3: index 2 is valid


def _set_position_inf(m: wc.PlanDecision) -> None:
    m.trajectory.positions[2 * 8 + 5] = math.inf  # sample 2 of 3


def _set_velocity_nan(m: wc.PlanDecision) -> None:
    m.trajectory.velocities[0] = math.nan


@pytest.mark.parametrize(
    "corrupt, field",
    [
        (lambda m: setattr(m, "evaluated_candidates", 5), "evaluated_candidates"),  # > n_candidates 4
        (_set_advantage_nan, "advantages"),
        (lambda m: setattr(m.trajectory, "period_ns", 0), "trajectory.period_ns"),
        (_set_position_inf, "trajectory.positions"),
        (_set_velocity_nan, "trajectory.velocities"),
        (lambda m: setattr(m.trajectory, "n_samples", wc.MAX_SETPOINT_SAMPLES + 1), "trajectory.n_samples"),
    ],
)
def test_validate_refuses_what_the_rust_validate_refuses(corrupt, field):
    m = _decision_message()
    m.validate()  # the intact message passes
    corrupt(m)
    with pytest.raises(wc.ValidationError) as err:
        m.validate()
    assert err.value.field == field


def test_values_outside_the_valid_part_are_not_checked():
    m = _decision_message()
    m.advantages[3] = math.nan  # not evaluated
    m.trajectory.positions[3 * 8] = math.nan  # beyond n_samples
    m.trajectory.n_samples, m.trajectory.period_ns = 0, 0  # no samples: no period needed
    m.validate()


@pytest.mark.parametrize(
    "reason, n_samples, fallback, executes",
    [
        (wc.DecisionReason.BestDegraded, 3, False, True),
        (wc.DecisionReason.FallbackDeadline, 3, True, True),  # candidate 0
        (wc.DecisionReason.FallbackShutdown, 0, True, False),
        (wc.DecisionReason.FallbackReplayedBatch, 0, True, False),
    ],
)
def test_executes_says_whether_there_are_setpoints(reason, n_samples, fallback, executes):
    m = _decision_message()
    m.reason, m.trajectory.n_samples = int(reason), n_samples
    m.validate()
    d = wc.Decision.from_message(m)
    assert (d.is_fallback, d.executes) == (fallback, executes)
