"""The rescue of saturated parameters in `fitting.fitter.fit_batch`: rounds that re-draw the
coordinates stuck on a bound from the user's seed, differ from round to round, keep the other
coordinates, stop when nothing is saturated, and recover a fit that a start on a bound
would otherwise lose.

The round mechanics are tested with a stand-in for the compiled solve (`run_lsq`) that
records its starting points, so that they compile nothing; one real fit shows the rescue at
work.
"""

from __future__ import annotations

import numpy as np
import pytest

from fitting import Samples, fitter, measure_eval, plans
from fitting.compiled_solve import SolveOutput
from fitting.fitter import fit, size_class
from fitting.parametrize import Parametrization

MODEL = "ggx+lambert"
PARAM = Parametrization.of(MODEL)
INSIDE = PARAM.pack({"ggx.alpha": 0.3, "ggx.f0": [0.5, 0.5, 0.5],
                     "lambert.albedo": [0.2, 0.3, 0.4]}).astype(np.float32)
LO, HI = PARAM.box()


def tiny_samples(count: int = 64) -> Samples:
    """A fittable sample set (the stand-in solve never looks at its values)."""
    plan = plans.uniform(count, seed=0)
    return Samples(plan.wi, plan.wo, np.full((count, 3), 0.1), plan.weight, {"source": "tiny"})


def output(y: np.ndarray, objective: np.ndarray) -> SolveOutput:
    batch = y.shape[0]
    return SolveOutput(
        y=y, natural=np.stack([np.asarray(PARAM.clipped_natural(v)) for v in y]),
        objective=objective,
        steps=np.ones(batch, int), code=np.zeros(batch, int),
        losses={name: objective for name in ("l2cos", "log", "rel", "cbrt")},
        sigma=np.zeros_like(y), rank=np.full(batch, PARAM.size))


class RecordingSolve:
    """Stands in for `fitting.compiled_solve.run_lsq` in `fitter`: records the starting points `(B, S, P)` of every call.
    The first call (the ordinary solve) ends at `first_best`; a rescue call ends at its first
    start with the objective `rescue_objective(round)`, a number or one per set (1.0: no
    better than the first)."""

    def __init__(self, first_best, rescue_objective=lambda call: 1.0):
        self.first_best = np.asarray(first_best, np.float32)
        self.rescue_objective = rescue_objective
        self.starts: list[np.ndarray] = []

    def __call__(self, settings, y0s, data):
        self.starts.append(np.array(y0s))
        batch = y0s.shape[0]
        if len(self.starts) == 1:
            return output(self.first_best, np.ones(batch)), 0.0, 0.0
        objective = np.broadcast_to(self.rescue_objective(len(self.starts) - 1), (batch,))
        return output(np.array(y0s[:, 0, :]), objective), 0.0, 0.0


def rescue_starts(monkeypatch, first_best, seed, starts=4, **kwargs):
    """The starting points of every rescue round of a two-set `fit_batch` whose ordinary
    solve ends at `first_best (2, P)`."""
    solve = RecordingSolve(first_best, **kwargs)
    monkeypatch.setattr(fitter, "run_lsq", solve)
    fitter.fit_batch(MODEL, [tiny_samples(), tiny_samples()], starts=starts, seed=seed)
    return solve.starts[1:]


def stuck(*coords) -> np.ndarray:
    """`INSIDE` with the given coordinates at the lower edge of the box."""
    y = INSIDE.copy()
    y[list(coords)] = LO[list(coords)]
    return y


def test_a_round_redraws_only_the_saturated_coordinates(monkeypatch):
    first = np.stack([stuck(0, 6), INSIDE])  # set 0: alpha and an albedo stuck; set 1: free
    rounds = rescue_starts(monkeypatch, first, seed=5)
    assert len(rounds) == fitter.RESCUE_ROUNDS  # no round improved: every round runs
    for starts in rounds:
        assert starts.shape == (2, 4, PARAM.size)
        free = np.ones(PARAM.size, bool)
        free[[0, 6]] = False
        np.testing.assert_array_equal(starts[0][:, free], np.broadcast_to(INSIDE[free],
                                                                          (4, free.sum())))
        np.testing.assert_array_equal(starts[1], np.broadcast_to(INSIDE, (4, PARAM.size)))
        redrawn = starts[0][:, [0, 6]]
        assert np.all((redrawn > LO[[0, 6]]) & (redrawn < HI[[0, 6]]))
        assert len(np.unique(redrawn[:, 0])) == 4  # each start its own draw


def test_rounds_differ_and_follow_the_users_seed(monkeypatch):
    first = np.stack([stuck(0), INSIDE])
    rounds = rescue_starts(monkeypatch, first, seed=5)
    draws = [r[0, :, 0] for r in rounds]
    for a in range(len(draws)):
        for b in range(a):
            assert not np.any(draws[a] == draws[b]), "two rounds drew the same starts"
    again = rescue_starts(monkeypatch, first, seed=5)
    other = rescue_starts(monkeypatch, first, seed=6)
    for r, s in zip(rounds, again, strict=True):
        np.testing.assert_array_equal(r, s)  # reproducible
    assert not np.any(other[0][0, :, 0] == rounds[0][0, :, 0])
    # the draws do not depend on how many coordinates are saturated (the old generator was
    # seeded with that count): set 0's alpha gets the same draws when set 1 is stuck too
    more = rescue_starts(monkeypatch, np.stack([stuck(0), stuck(1, 2, 3)]), seed=5)
    for r, m in zip(rounds, more, strict=True):
        np.testing.assert_array_equal(m[0, :, 0], r[0, :, 0])


def test_rounds_stop_once_nothing_is_saturated(monkeypatch):
    first = np.stack([stuck(0), INSIDE])
    # the rescue's first start ends inside the box with a lower objective: it is kept, and
    # no further round runs
    rounds = rescue_starts(monkeypatch, first, seed=5,
                           rescue_objective=lambda call: 0.5)
    assert len(rounds) == 1
    nothing_stuck = rescue_starts(monkeypatch, np.stack([INSIDE, INSIDE]), seed=5)
    assert nothing_stuck == []


def test_the_rescued_result_is_kept_only_where_it_is_better(monkeypatch):
    """Set 0's first rescue ends better (0.5 < 1): it keeps it, inside the box, and needs no
    more rounds; set 1's ends worse (2): it keeps its first result, still stuck, and the
    later rounds start again from that."""
    solve = RecordingSolve(np.stack([stuck(0), stuck(0)]),
                           rescue_objective=lambda call: np.array([0.5, 2.0]))
    monkeypatch.setattr(fitter, "run_lsq", solve)
    better, worse = fitter.fit_batch(MODEL, [tiny_samples(), tiny_samples()], starts=2, seed=3)
    rescued = solve.starts[1][0, 0, :]  # where set 0's first rescue solve ended
    assert better.value == 0.5 and better.on_bound == []
    assert better.params["ggx.alpha"] == pytest.approx(float(np.exp(rescued[0])), rel=1e-6)
    assert worse.value == 1.0 and worse.on_bound == ["ggx.alpha"]
    assert len(solve.starts) == 1 + fitter.RESCUE_ROUNDS
    for later in solve.starts[2:]:
        np.testing.assert_array_equal(later[1, :, 1:], np.broadcast_to(INSIDE[1:], (2, 6)))


@pytest.fixture(scope="module")
def gold():
    bsdf = {"type": "roughconductor", "distribution": "ggx", "alpha": 0.3, "material": "Au"}
    return measure_eval(bsdf, plans.uniform(3000, seed=2))


def test_the_rescue_recovers_a_conductor_started_on_a_bound(gold, monkeypatch):
    """One start with the edge tint at 0 (its logistic coordinate at the box's edge, where its
    gradient vanishes): the solve alone stays there with a poor fit; the rescue re-draws the
    tint and recovers Mitsuba's gold (noise-free data of the same model: loss ~0)."""
    size = size_class(len(gold))
    options = dict(loss="log", starts=1, seed=0, size=size, init={"edge_tint": [1e-6] * 3})
    monkeypatch.setattr(fitter, "RESCUE_ROUNDS", 0)
    alone = fit("ggx-conductor", gold, **options)
    monkeypatch.undo()
    rescued = fit("ggx-conductor", gold, **options)
    assert alone.on_bound and alone.value > 1e-4, alone.summary()
    assert rescued.on_bound == [] and rescued.value < 1e-9, rescued.summary()
    assert rescued.params["alpha"] == pytest.approx(0.3, rel=1e-3)
    from brdf.mitsuba.presets import conductor_preset

    r0, tint = conductor_preset("Au").reflectivity_and_edge_tint()
    np.testing.assert_allclose(rescued.params["reflectivity"], r0, rtol=1e-3)
    np.testing.assert_allclose(rescued.params["edge_tint"], tint, rtol=1e-2)
