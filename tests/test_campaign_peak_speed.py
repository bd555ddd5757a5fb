"""The Assumption 3 label's peak obstacle speed (sampling.peak_obstacle_speed) against
the formula it replaces, float for float."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from flightlab.campaign.sampling import _squared_norms, peak_obstacle_speed, sample_run
from flightlab.campaign.spec import load_campaign
from flightvf.scenario import scenario_from_dict

wide = st.floats(-1e6, 1e6, allow_nan=False, allow_subnormal=True)


@settings(max_examples=80, deadline=None)
@given(
    v=arrays(
        np.float64,
        st.tuples(st.integers(1, 9), st.integers(1, 40), st.sampled_from([2, 3])),
        elements=wide,
    )
)
def test_squared_norms_sum_as_the_reduction_does(v):
    assert np.array_equal(_squared_norms(v), (v * v).sum(axis=2))
    assert float(np.sqrt(_squared_norms(v).max())) == float(np.sqrt((v * v).sum(axis=2)).max())


def test_campaign_labels_unchanged():
    spec = load_campaign("paper-family")
    for i in range(12):
        sample = sample_run(spec, i)
        sc = scenario_from_dict(sample.scenario)
        ts = np.linspace(0.0, sc.duration, 64)
        old = 0.0
        for ob in sc.obstacles:
            v = ob.sample_many(ts)[1]
            old = max(old, float(np.sqrt((v * v).sum(axis=2)).max()))
        assert peak_obstacle_speed(sc.obstacles, sc.duration) == old
        assert sample.labels["max_obstacle_speed"] == old
