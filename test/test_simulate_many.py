"""simulate_many (runs in lockstep, arrays over runs) against simulate (one run, floats).

Both run the same code (bench/plant.py, bench/simulate.py over FLOATS or ARRAYS), so the only
difference is numpy's tanh against math.tanh in the Coulomb friction: they differ by at most 2 ulp
(4.4e-16 relative) on about a quarter of arguments; sqrt, +-*/ and rounding are IEEE-exact in both.
The closed loop carries those ulps on without growing them much: the signals agree to ~1e-10 of
their range (the largest, velocity against a stiff compliant lock). RTOL = 1e-8 of each signal's
range leaves room, and is still far below any physical effect (1e-8 of 5 um is 5e-14 m).
Two switches could turn an ulp into a visible step: the encoder's rounding at a quantization
boundary and a friction lock's stick/slip test (a slip one sub-step earlier). Neither happens
on these seeds: were one to, the signal comparison below would fail loudly, not pass wrongly.
"""
from dataclasses import replace

import numpy as np
import pytest

from eha_fdd.bench.params import BenchParams, IntegrationParams
from eha_fdd.bench.scenarios import random_scenario, table_case, with_
from eha_fdd.bench.simulate import SIGNALS, simulate, simulate_many
from eha_fdd.core.params import DetectorParams
from eha_fdd.studies.operating import lock_kind
from eha_fdd.studies.table import detect

RTOL = 1e-8
# (seed, jammed): the six reference kinds, free runs and every lock kind (asserted below)
SEEDS = ((11, False), (1, False), (2, True), (7, True), (9, True), (4, True), (16, True), (5, True))


def _cut(scenario):
    """Free runs to 24 s, jammed ones 1.5 s past their lock: the detector's warm-up, the lock and
    the demand after it, in a few seconds of simulation.
    """
    return replace(scenario, end_s=24.0 if scenario.jam_s is None else scenario.jam_s + 1.5)


@pytest.fixture(scope="module")
def seeded():
    runs = [(_cut(s), p) for s, p in (random_scenario(seed, jammed) for seed, jammed in SEEDS)]
    return runs, [simulate(s, p) for s, p in runs], simulate_many(runs, min_lockstep=1)


def _assert_same(one: dict, many: dict, name: str) -> None:
    assert set(many) == set(one)
    for key in SIGNALS:
        assert many[key].shape == one[key].shape, f"{name} {key}"
        assert many[key].dtype == one[key].dtype, f"{name} {key}"
        scale = float(np.max(np.abs(one[key]))) if one[key].dtype != bool else 0.0
        np.testing.assert_allclose(many[key], one[key], rtol=0, atol=RTOL * scale, err_msg=f"{name} {key}")
    # the stamps, the lock's engagement and the noise are not computed through tanh: exact
    for key in ("t", "reference_m", "locked"):
        np.testing.assert_array_equal(many[key], one[key], err_msg=f"{name} {key}")


def test_the_seeds_cover_every_reference_and_lock_kind(seeded):
    runs, _, _ = seeded
    assert {s.reference for s, _ in runs} == {"sine", "sawtooth", "steps", "random", "move", "hold"}
    assert {lock_kind(p.rig) if s.jammed else "free" for s, p in runs} == {"free", "rigid", "compliant", "friction"}


def test_lockstep_runs_give_the_signals_of_one_run_at_a_time(seeded):
    runs, ones, manys = seeded
    for (scenario, _), one, many in zip(runs, ones, manys):
        _assert_same(one, many, scenario.name)


def test_lockstep_runs_give_the_same_detection(seeded):
    runs, ones, manys = seeded
    params = DetectorParams()
    flagged = 0
    for (scenario, _), one, many in zip(runs, ones, manys):
        a, b = detect(one, params), detect(many, params)
        assert a["jam_index"] == b["jam_index"], scenario.name
        if a["jam_index"] >= 0:
            flagged += 1
            assert one["t"][a["jam_index"]] == many["t"][b["jam_index"]]
    assert flagged > 0       # the verdicts compared include raised flags


def test_a_batch_mixing_start_end_and_jam_times():
    """Runs of different lengths across noise blocks (1000 samples), locked at different
    samples or never, one on the default rig (None); each as simulate gives it.
    """
    runs = [(with_(table_case(1), start_s=18.5, end_s=21.2), None),
            (with_(table_case(2), start_s=17.0, end_s=18.3), BenchParams()),
            (with_(table_case(3), start_s=19.2, end_s=20.9, jam_s=20.25), None),
            random_scenario(12, True)]
    runs[3] = (replace(runs[3][0], start_s=21.0, end_s=runs[3][0].jam_s + 0.4), runs[3][1])
    manys = simulate_many(runs, min_lockstep=1)
    assert [len(m["t"]) for m in manys] == [2700, 1300, 1700, int(round((runs[3][0].end_s - 21.0) * 1e3))]
    for (scenario, params), many in zip(runs, manys):
        _assert_same(simulate(scenario, params), many, scenario.name)
    assert not manys[1]["locked"].any() and manys[0]["locked"].any() and manys[2]["locked"].any()


def test_a_subset_of_signals():
    run = (with_(table_case(2), start_s=18.9, end_s=19.3), None)
    (many,) = simulate_many([run], signals=("t", "position_m", "locked"), min_lockstep=1)
    one = simulate(*run)
    assert list(many) == ["t", "position_m", "locked"]
    np.testing.assert_array_equal(many["t"], one["t"])
    np.testing.assert_allclose(many["position_m"], one["position_m"], rtol=0, atol=RTOL * 0.05)
    # below min_lockstep: one at a time, on floats, so exactly simulate's numbers
    (alone,) = simulate_many([run], signals=("position_m",))
    np.testing.assert_array_equal(alone["position_m"], one["position_m"])
    assert simulate_many([]) == []


def test_runs_must_share_the_substeps_and_name_real_signals():
    scenario = with_(table_case(2), end_s=17.1)
    finer = replace(BenchParams(), integration=IntegrationParams(substeps=8))
    with pytest.raises(ValueError, match="integration.substeps"):
        simulate_many([(scenario, None), (scenario, finer)])
    with pytest.raises(ValueError, match="simulate_many signals: pressure"):
        simulate_many([(scenario, None)], signals=("t", "pressure"))
    with pytest.raises(ValueError, match="end_s inf"):
        simulate_many([(with_(scenario, end_s=float("inf")), None)])


def test_operating_cache_from_lockstep_batches(tmp_path):
    """studies.operating.simulate_runs: each cached run as simulate gives it (the detector's inputs
    and the facts), a run already cached left as it is.
    """
    import json

    from eha_fdd.studies.operating import INPUTS, load_run, simulate_runs

    end_s = 17.6
    first = simulate_runs([3], False, tmp_path, 1000.0, end_s, workers=1)[0]
    before = first.read_bytes()
    (tmp_path / "free-5.partial.npz").write_bytes(b"cut off mid-write")     # a killed run's leftover
    paths = simulate_runs([5, 3, 8], False, tmp_path, 1000.0, end_s, workers=2)
    assert [p.name for p in paths] == ["free-5.npz", "free-3.npz", "free-8.npz"]
    assert first.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths)
    for seed, path in zip((5, 3, 8), paths):
        facts, cols = load_run(path)
        scenario, bench = random_scenario(seed, False)
        one = simulate(replace(scenario, end_s=end_s), bench)
        assert facts["seed"] == seed and facts["kind"] == "free" and facts["start_s"] == 17.0
        assert json.loads(json.dumps(facts)) == facts and facts["position_resolution_m"] == \
            bench.sensors.position_resolution_m
        for key, col in zip(INPUTS, cols):
            np.testing.assert_allclose(col, one[key], rtol=0, atol=RTOL * np.max(np.abs(one[key])))
