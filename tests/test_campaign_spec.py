"""Campaign files: validation names the field; distributions stay in their ranges."""

import math
import subprocess
import sys

import numpy as np
import pytest

from flightlab.campaign.report import clopper_pearson_upper
from flightlab.campaign.spec import (
    EXAMPLES,
    CampaignError,
    Dist,
    load_campaign,
    parse_campaign,
    parse_dist,
)


def test_shipped_examples_validate():
    names = sorted(p.stem for p in EXAMPLES.glob("*.toml"))
    assert {"paper-family", "tiny", "unsafe-fast-obstacles"} <= set(names)
    for name in names:
        spec = load_campaign(name)
        assert spec.runs >= 1 and spec.name


@pytest.mark.parametrize(
    "data, field",
    [
        ({"runs": 0}, "runs"),
        ({"seed": -1}, "seed"),
        ({"mode": "hover"}, "mode"),
        ({"dt": 0.5}, "dt"),
        ({"dimension": 4}, "dimension"),
        ({"params": {"h": [0.3, 0.1]}}, "params.h"),
        ({"params": {"h": -0.1}}, "params.h"),
        ({"params": {"k_B": {"log": [0.0, 1.0]}}}, "params.k_B.log[0]"),
        ({"curve": {"height": {"log": [0.0, 1.0]}}}, "curve.height.log"),
        ({"curve": {"height": {"log": [2.0, 1.0]}}}, "curve.height.log"),
        ({"params": {"B_in": 0.2, "B_in0": 0.1}}, "params.B_in0"),
        ({"params": {"gain": 1.0}}, "params.gain"),
        ({"obstacles": {"shape": "teapot"}}, "obstacles.shape"),
        ({"obstacles": {"shape": {"choices": ["box", "cone"]}}}, "obstacles.shape.choices[1]"),
        ({"obstacles": {"count": 1.5}}, "obstacles.count"),
        ({"obstacles": {"beyond_speed": [0.5, 2.0]}}, "obstacles.beyond_speed[0]"),
        ({"sensor": {"dropout": 1.5}}, "sensor.dropout"),
        ({"curve": {"kind": "spiral"}}, "curve.kind"),
        ({"curve": "circle"}, "curve"),
        ({"agents": 7}, "agents"),
        ({"agents": [1, 2], "mode": "sitl"}, "agents"),
        ({"agents": 2, "robot": {"max_speed": 1.0}}, "robot.max_speed"),
        ({"team": {"directions": "sideways"}}, "team.directions"),
        ({"speling": 1}, "speling"),
    ],
)
def test_bad_fields_are_named(data, field):
    with pytest.raises(CampaignError) as exc:
        parse_campaign(data)
    assert exc.value.field == field
    assert str(exc.value).startswith(field + ":")


def test_bad_toml_file_is_reported(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("runs = = 3\n")
    with pytest.raises(CampaignError, match="not valid TOML"):
        load_campaign(path)


def test_distributions_stay_in_range_and_consume_one_draw():
    rng = np.random.default_rng(0)
    uni = parse_dist([0.5, 2.0], "x")
    log = parse_dist({"log": [1.0, 100.0]}, "x")
    ints = parse_dist([1, 3], "x", integer=True)
    cho = parse_dist({"choices": ["a", "b", "c"]}, "x", allowed=("a", "b", "c"))
    u = [uni.sample(rng) for _ in range(2000)]
    g = [log.sample(rng) for _ in range(2000)]
    k = [ints.sample(rng) for _ in range(2000)]
    c = [cho.sample(rng) for _ in range(2000)]
    assert 0.5 <= min(u) and max(u) <= 2.0
    assert 1.0 <= min(g) and max(g) <= 100.0
    # log-uniform: about half of the draws below the geometric mean 10.
    assert 0.45 < np.mean(np.array(g) < 10.0) < 0.55
    assert set(k) == {1, 2, 3} and set(c) == {"a", "b", "c"}
    # Every distribution, fixed ones included, uses exactly one draw (stable streams).
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    Dist("fixed", (1.0,)).sample(a)
    b.random()
    assert a.random() == b.random()


def test_fingerprint_ignores_run_count_not_seed():
    base = load_campaign("tiny")
    assert base.with_overrides(runs=500).fingerprint() == base.fingerprint()
    assert base.with_overrides(seed=base.seed + 1).fingerprint() != base.fingerprint()


def test_clopper_pearson_bound_is_beta_ppf_without_scipy_stats():
    """The bound is Beta(k + 1, n − k)'s 0.95 quantile to the bit, and a report does not
    pay for importing scipy.stats (~0.8 s of every `campaign run`)."""
    from scipy.stats import beta

    for n in [*range(1, 120), 1000, 2100, 10_000]:
        for k in range(min(n, 40)):
            assert clopper_pearson_upper(k, n) == float(beta.ppf(0.95, k + 1, n - k)), (k, n)
    code = (
        "import sys; from flightlab.campaign.report import clopper_pearson_upper as u; "
        "u(3, 100); print('scipy.stats' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_clopper_pearson_upper_bound():
    from scipy.stats import binomtest

    # k = 0: 1 - alpha^(1/n) (the "rule of three" ~ 3/n).
    assert clopper_pearson_upper(0, 1000) == pytest.approx(1 - 0.05 ** (1 / 1000), rel=1e-9)
    assert clopper_pearson_upper(0, 1000) == pytest.approx(3 / 1000, rel=0.01)
    for k, n in [(1, 20), (7, 100), (50, 60)]:
        # The two-sided 90 % exact interval's upper end is the one-sided 95 % bound.
        ci = binomtest(k, n).proportion_ci(confidence_level=0.90, method="exact")
        assert clopper_pearson_upper(k, n) == pytest.approx(ci.high, rel=1e-9)
        assert clopper_pearson_upper(k, n) > k / n
    assert clopper_pearson_upper(5, 5) == 1.0
    assert math.isclose(clopper_pearson_upper(0, 1), 0.95)


@pytest.mark.parametrize(
    "data, field, rule",
    [
        ({"obstacles": {"count": 1_000_000}}, "obstacles.count", "<= 32"),
        ({"obstacles": {"count": [1, 1_000_000]}}, "obstacles.count[1]", "<= 32"),
        ({"obstacles": {"spacing": 1e-5}}, "obstacles.spacing", "too fine"),
        ({"obstacles": {"size": 1e6}}, "obstacles.spacing", "too fine"),
        ({"runs": 10**9}, "runs", "1000000"),
        ({"duration": 1e9}, "duration", "<= 3600"),
        ({"dt": 1e-9}, "dt", "steps per run"),
        ({"sensor": {"rate": 1e9}}, "sensor.rate", "<= 1000"),
        ({"sitl": {"control_rate": 1e9}}, "sitl.control_rate", "<= 1000"),
    ],
)
def test_every_size_is_bounded(data, field, rule):
    with pytest.raises(CampaignError) as exc:
        parse_campaign(data)
    assert exc.value.field == field and rule in exc.value.rule, str(exc.value)


def test_file_errors_give_file_line_field(tmp_path):
    path = tmp_path / "fam.toml"
    path.write_text('name = "x"\nruns = 10\n\n[obstacles]\nshape = "box"\ncount = 1000000\n')
    with pytest.raises(CampaignError) as exc:
        load_campaign(path)
    assert exc.value.line == 6 and exc.value.file == str(path)
    assert str(exc.value).startswith(f"{path}:6: obstacles.count: must be <= 32")
    path.write_text("runs = = 3\n")
    with pytest.raises(CampaignError) as exc:
        load_campaign(path)
    assert str(exc.value).startswith(f"{path}:1: not valid TOML")
    with pytest.raises(CampaignError, match="no such file"):
        load_campaign(tmp_path / "missing.toml")


def test_overrides_keep_the_source(tmp_path):
    path = tmp_path / "fam.toml"
    path.write_text('name = "x"\nruns = 10\n')
    spec = load_campaign(path).with_overrides(runs=3)
    assert spec.source == str(path) and spec.runs == 3


def test_a_kinematic_campaign_imports_no_vehicle_model():
    """Loading a kinematic campaign and flying one of its runs needs the field, not the
    vehicle model: its compiled margin kernels (loaded at import, ~0.1-0.2 s) and the
    quadrotor stay out of the process."""
    code = (
        "import sys; from flightlab.campaign.spec import load_campaign; "
        "spec = load_campaign('paper-family'); "
        "loaded = [m for m in ('flightvf.vehicle_model', 'flightvf.margin_kernel') "
        "if m in sys.modules]; "
        "from flightlab.campaign.execute import execute_run; execute_run(spec, 0); "
        "loaded += [m for m in ('flightvf.vehicle_model', 'flightvf.margin_kernel', "
        "'flightvf.outer_loop', 'sim', 'pybullet') if m in sys.modules]; print(loaded)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
