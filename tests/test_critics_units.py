"""Unit conversions of critic values to RTG/CTG units: known answers and slow references."""

from __future__ import annotations

import numpy as np
import pytest
from test_critics_cmdp import single_thread  # noqa: F401

from cqdt import _relabel
from cqdt.critics.config import discounted_threshold
from cqdt.critics.units import discounted_weight, horizon_factor, timed_factor, to_rtg_units
from cqdt.data.trajectories import Trajectories
from cqdt.errors import ConfigError, InvalidDatasetError


def _slow_positions(terminals, timeouts):
    t, rem, term = [], [], []
    start = 0
    for i in range(len(terminals)):
        if terminals[i] or timeouts[i]:
            length = i - start + 1
            for j in range(length):
                t.append(j)
                rem.append(length - j)
                term.append(bool(terminals[i]))
            start = i + 1
    return np.array(t), np.array(rem), np.array(term)


def test_trajectory_positions_match_slow_reference() -> None:
    rng = np.random.default_rng(3)
    done = rng.random(200) < 0.1
    done[-1] = True
    terminals = done & (rng.random(200) < 0.5)
    timeouts = done & ~terminals
    got = Trajectories.from_flags(terminals, timeouts).positions()
    want = _slow_positions(terminals, timeouts)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)


def test_tail_without_flag_is_an_error_or_open() -> None:
    terminals = np.array([0, 0, 1, 0, 0], bool)
    timeouts = np.zeros(5, bool)
    with pytest.raises(InvalidDatasetError, match="2 step\\(s\\) from index 3"):
        Trajectories.from_flags(terminals, timeouts)
    index = Trajectories.from_flags(terminals, timeouts, tail="open")
    t, rem, term = index.positions()
    np.testing.assert_array_equal(t, [0, 1, 2, 0, 1])
    np.testing.assert_array_equal(rem, [3, 2, 1, 2, 1])
    np.testing.assert_array_equal(term, [True, True, True, False, False])
    assert index.offsets.tolist() == [0, 3, 5] and index.tail_steps == 2
    dropped = Trajectories.from_flags(terminals, timeouts, tail="drop")
    assert dropped.offsets.tolist() == [0, 3] and dropped.n_steps == 3
    assert dropped.tail_steps == 2 and dropped.ends_terminal.tolist() == [True]


def test_discounted_weight_and_threshold_known_values() -> None:
    np.testing.assert_allclose(discounted_weight(np.array([1, 2, 3]), 0.5), [1.0, 1.5, 1.75])
    # osrl.md §3: T = 300 gives 0.3170 κ, T = 200 gives 0.4330 κ at γ = 0.99.
    assert discounted_threshold(10.0, 0.99, 300) == pytest.approx(3.170, abs=5e-4)
    assert discounted_threshold(10.0, 0.99, 200) == pytest.approx(4.330, abs=5e-4)


def test_horizon_units_recover_rtg_of_a_constant_reward() -> None:
    gamma, scale, r, length = 0.9, 0.1, 2.0, 7
    rem = np.arange(length, 0, -1)
    true_rtg = r * rem
    # Terminal-ended trajectory: the critic's exact value is a finite discounted sum.
    q_term = scale * r * discounted_weight(rem, gamma)
    f = horizon_factor(rem, np.ones(length, bool), gamma, bootstrap_timeouts=True)
    np.testing.assert_allclose(
        to_rtg_units(q_term[None], scale=scale, units="horizon", factor=f)[0], true_rtg, rtol=1e-5
    )
    # Timeout-ended, bootstrapped through: the value is the infinite discounted sum.
    q_boot = np.full(length, scale * r / (1 - gamma))
    f = horizon_factor(rem, np.zeros(length, bool), gamma, bootstrap_timeouts=True)
    np.testing.assert_allclose(
        to_rtg_units(q_boot[None], scale=scale, units="horizon", factor=f)[0], true_rtg, rtol=1e-5
    )
    # Literal: rescale only, so it keeps the discount (under-estimates long horizons).
    lit = to_rtg_units(q_term[None], scale=scale, units="literal")[0]
    np.testing.assert_allclose(lit, r * discounted_weight(rem, gamma), rtol=1e-5)
    assert lit.dtype == np.float32 and (lit[:-1] < true_rtg[:-1]).all()


def test_unknown_units_are_rejected() -> None:
    with pytest.raises(ConfigError, match="units"):
        to_rtg_units(np.zeros((1, 2)), scale=1.0, units="discounted")  # type: ignore[arg-type]


def _slow_discounted_ctg(values, offsets, gamma):
    out = np.zeros(len(values))
    for a, b in zip(offsets[:-1], offsets[1:], strict=True):
        acc = 0.0
        for i in range(b - 1, a - 1, -1):
            acc = float(values[i]) + gamma * acc
            out[i] = acc
    return out


def test_discounted_returns_to_go_match_a_slow_reference() -> None:
    rng = np.random.default_rng(5)
    values = rng.integers(0, 2, 300).astype(np.float32)
    offsets = np.unique(np.concatenate([[0, 300], rng.integers(1, 300, 25)])).astype(np.int64)
    for gamma in (0.5, 0.99, 1.0):
        got = _relabel.discounted_returns_to_go(values, offsets, gamma)
        np.testing.assert_allclose(got, _slow_discounted_ctg(values, offsets, gamma), rtol=1e-12)
    with pytest.raises(ValueError, match="gamma"):
        _relabel.discounted_returns_to_go(values, offsets, 0.0)


def test_timed_factor_known_answer_and_a_perfect_critic() -> None:
    # One trajectory with costs [0, 1, 0, 1] (γ = 0.5): C = [2, 2, 1, 1],
    # C^γ = [0.625, 1.25, 0.5, 1]; a second one without cost keeps the horizon factor.
    costs = np.array([0, 1, 0, 1, 0, 0], np.float32)
    offsets = np.array([0, 4, 6], np.int64)
    horizon = np.full(6, 7.0)
    got = timed_factor(costs, offsets, 0.5, horizon)
    np.testing.assert_allclose(got, [3.2, 1.6, 2.0, 1.0, 7.0, 7.0])
    # A critic that knows the data's discounted cost-to-go reads the true CTG in timed
    # units, and late costs make the horizon conversion under-read it.
    rng = np.random.default_rng(0)
    n, gamma, scale = 200, 0.99, 0.1
    late = (np.arange(n) > 150).astype(np.float32) * (rng.random(n) < 0.5)
    off = np.array([0, n], np.int64)
    q = scale * _slow_discounted_ctg(late, off, gamma)
    rem = np.arange(n, 0, -1)
    f_h = horizon_factor(rem, np.ones(n, bool), gamma, bootstrap_timeouts=False)
    f_t = timed_factor(late, off, gamma, f_h)
    true_ctg = _slow_discounted_ctg(late, off, 1.0)
    timed = to_rtg_units(q[None], scale=scale, units="timed", factor=f_t)[0]
    np.testing.assert_allclose(timed, true_ctg, rtol=1e-5)
    horizon_read = to_rtg_units(q[None], scale=scale, units="horizon", factor=f_h)[0]
    assert horizon_read[0] < 0.6 * true_ctg[0]
