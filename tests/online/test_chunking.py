"""The stream's output does not depend on where the chunks end: any chunking gives identical estimates.

Identical means every field of every estimate, windows included, bit for bit: each step of the
estimator happens at a definite sample of the stream, whatever the chunks. The property is checked
on a clean stretch and on a damaged one (NaN, a saturated stretch, a missing and an extra index
pulse, a stalled encoder), since the code paths of bad input must be chunk-free too.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

RUN = "d1_fr_v090_step"
STOP = 16000  # 1.6 s: the warm-up and about 14 estimated revolutions


def _same(a, b) -> bool:
    if len(a) != len(b):
        return False
    for x, y in zip(a, b, strict=True):
        rx, ry = x.row(), y.row()
        for key in rx:
            u, v = rx[key], ry[key]
            if isinstance(u, float) and isinstance(v, float) and math.isnan(u) and math.isnan(v):
                continue
            if u != v:
                return False
        if (x.windows is None) != (y.windows is None):
            return False
        if x.windows is not None and not np.array_equal(x.windows, y.windows):
            return False
    return True


@pytest.fixture(scope="module")
def clean(raw_runs):
    return raw_runs(RUN)


@pytest.fixture(scope="module")
def damaged(raw_runs, clean):
    """The same stretch with every kind of bad input the estimator must survive."""
    s = clean.signals
    ax, ay, az = s.ax.copy(), s.ay.copy(), s.az.copy()
    encoder, index = s.encoder.copy(), s.index.copy()
    pulses = np.flatnonzero(index)
    ax[pulses[5] + 300 : pulses[5] + 330] = np.nan
    az[pulses[7] + 350 : pulses[7] + 390] = s.range_g
    index[pulses[9] : pulses[9] + 2] = 0  # a missing pulse
    index[pulses[10] + 200] = 1  # an extra one
    encoder[pulses[12] : pulses[12] + 900] = encoder[pulses[12]]  # the encoder stalls, then jumps
    return replace(clean, signals=replace(s, ax=ax, ay=ay, az=az, encoder=encoder, index=index))


@pytest.fixture(scope="module")
def references(stream_config, quick_models, streamer, clean, damaged):
    """Each stretch fed whole, once: what every chunking must reproduce."""
    out = {}
    for name, run in (("clean", clean), ("damaged", damaged)):
        estimates, _ = streamer(stream_config, run, [10**9], quick_models.predictor(), stop=STOP)
        out[name] = estimates
    return out


def test_the_reference_stretches_are_worth_testing(references):
    clean, damaged = references["clean"], references["damaged"]
    assert len(clean) >= 12 and all(np.isfinite(e.forces["Fz"]) for e in clean if e.usable)
    assert sum(e.usable for e in clean) >= 11
    reasons = " ".join(e.reason or "" for e in damaged)
    for expected in ("NaN samples", "saturated samples", "missing_index", "extra_index", "encoder_glitch"):
        assert expected in reasons


chunk_sizes = st.lists(
    st.one_of(st.integers(1, 8), st.integers(9, 700), st.integers(701, 6000)), min_size=1, max_size=40
)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(sizes=chunk_sizes, which=st.sampled_from(["clean", "damaged"]))
def test_any_chunking_gives_identical_estimates(
    sizes, which, stream_config, quick_models, streamer, clean, damaged, references
):
    run = clean if which == "clean" else damaged
    estimates, _ = streamer(stream_config, run, sizes, quick_models.predictor(), stop=STOP)
    assert _same(estimates, references[which])


def test_one_sample_at_a_time_gives_identical_estimates(
    stream_config, quick_models, streamer, damaged, references
):
    estimates, est = streamer(stream_config, damaged, [1], quick_models.predictor(), stop=STOP)
    assert est.stats.chunks == STOP
    assert _same(estimates, references["damaged"])


def test_the_causal_filter_is_chunk_free_too(stream_config, streamer, clean):
    config = replace(stream_config, filter="causal")
    whole, _ = streamer(config, clean, [10**9], stop=STOP)
    pieces, _ = streamer(config, clean, [1, 37, 5, 991, 2], stop=STOP)
    assert len(whole) >= 12 and _same(pieces, whole)


def test_the_rolling_witnesses_judge_the_last_passages_like_the_batch_shares():
    """The stream's run-level doubt: more than max_share of the found passages disagreeing, or
    fewer than half found, over its last ``size`` passages (the current one included)."""
    from tirelake.online.passage import RollingWitnesses

    w = RollingWitnesses(size=10)
    for _ in range(4):
        w.add(True, False)
    assert not w.doubtful(True, True, 0.2)  # 5 found, 1 disagrees: 20 % is not more than 20 %
    w.add(True, True)
    assert w.doubtful(True, True, 0.2)  # 6 found, 2 disagree: 33 %
    for _ in range(10):  # the disagreements leave the window
        w.add(True, False)
    assert not w.doubtful(True, False, 0.2) and w.found == 10 and w.disagreeing == 0
    for _ in range(6):
        w.add(False, False)
    assert w.doubtful(True, False, 0.2)  # 5 of 11 found: fewer than half
    fresh = RollingWitnesses(size=10)
    assert not fresh.doubtful(True, True, 0.0)  # too few passages seen to judge a run
