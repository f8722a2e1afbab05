"""The gait cycles of a knee's stream (`rlks_ros.gait.stream`): the simulator's stream gives the
simulator's own features, and a damaged stream never gives a plausible-looking wrong one.

What holds exactly and what within a tolerance: at the walker's own rate (500 Hz) a stream's
features equal the walker's to 1e-9 (the same samples, durations from integer-nanosecond stamps);
at 250 Hz with the device's phase, or with jitter or single missing samples, within 0.1 deg and
4 ms (a phase boundary moves by at most one sample period). Phases detected at 250 Hz are within
that on the 10 cycles per weight here, not always: over 200 (`rlks bench stream`) one cycle in a
hundred at 0.08 was cut several samples off."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from rlks_ros.contract import prescribed_impedance
from rlks_ros.gait import CycleSegmenter, KneeSample, StampPairing, StreamLimits
from rlks_ros.gait.stream import NO_PHASE
from sim_nodes.prosthesis.plant import GaitPlant
from sim_nodes.prosthesis.stream import stream_match

PEAK_TOL, DURATION_TOL = math.radians(0.1), 0.004 + 1e-9  # 4 ms, one 250 Hz period, inclusive


def _walk(body_weight: float, cycles: int, rate: float | None, with_phase: bool, seed: int = 3):
    """The walker's cycles (features, failed, start stamp) and its stream."""
    imp = prescribed_impedance()
    rng = np.random.default_rng(seed)
    internal, stream = [], []
    with GaitPlant(body_weight, imp, variability=1.0, seed=seed) as plant:
        streamer = plant.streamer(rate, with_phase)
        for k in range(cycles):
            cmd = imp * (1 + rng.uniform(-0.2, 0.2, imp.shape)) if k % 4 == 3 else imp
            start = streamer.next_start_ns
            c = plant.run(cmd)
            internal.append((c.features, c.fell, start))
            stream += streamer.cycle(plant.last_result)
    return internal, stream, streamer.rate_hz


def _segment(stream, rate):
    seg = CycleSegmenter(StreamLimits(rate_hz=rate))
    return [c for s in stream if (c := seg.push(s)) is not None]


def _match(cycle, internal, period_ns):
    near = [x for x in internal if abs(x[2] - cycle.start_ns) <= period_ns]
    return near[0] if near else None


def test_the_stream_gives_the_walkers_features_at_three_body_weights():
    """`sim_nodes.prosthesis.stream.stream_match` (`rlks bench stream` runs it over 200 cycles)."""
    for e in stream_match(cycles=10):
        exact = e["rate_hz"] == 500.0
        # the first cycle; the detector's first two heel strikes; below the walker's rate the last
        # heel strike may fall between two samples, and the last cycle closes with the next one
        lost = (1 if e["phase"] == "device" else 3) + (not exact)
        assert e["cycles_cut"] >= e["cycles_walked"] - lost and e["marked"] == e["walker_failed"] == 0, e
        assert e["compared"] == e["cycles_cut"] and e["unmatched"] == 0, e
        if exact:
            assert e["worst_peak_deg"] <= 1e-9 and e["worst_duration_ms"] <= 1e-9, e
        else:
            assert e["worst_peak_deg"] <= 0.1 and e["worst_duration_ms"] <= 4.0 + 1e-9, e


@pytest.fixture(scope="module")
def clean():
    internal, stream, hz = _walk(0.10, 14, None, True, seed=5)
    return stream, hz, _segment(stream, hz)


def _no_phase(stream):
    return [replace(s, phase=NO_PHASE) for s in stream]


def _damage(stream, kind, rng, period_ns):
    """A damaged copy of ``stream`` and the stamps where the damage is (each must fall in a cycle
    that is marked or not published)."""
    s = list(stream)
    n = len(s)
    at = []
    if kind == "drops":
        keep = rng.random(n) >= 0.10
        return [x for x, k in zip(s, keep, strict=True) if k], []  # judged by the match alone
    if kind == "single drops":  # one sample now and then: within the limits, the cycles stay valid
        idx = set(rng.choice(np.arange(5, n - 5, 7), size=n // 40, replace=False).tolist())
        return [x for i, x in enumerate(s) if i not in idx], []
    if kind == "jitter":
        j = rng.uniform(-0.2, 0.2, n) * period_ns
        return [replace(x, stamp_ns=int(x.stamp_ns + d)) for x, d in zip(s, j, strict=True)], []
    for i in rng.choice(np.arange(600, n - 600), size=3, replace=False):
        i = int(i)
        at.append(s[i].stamp_ns)
        if kind == "duplicates":
            s.insert(i, s[i])
        elif kind == "reordered":
            s[i], s[i + 1] = s[i + 1], s[i]
        elif kind == "nan burst":
            for k in range(i, i + 15):
                s[k] = replace(s[k], theta=math.nan)
        elif kind == "gap":
            s = s[:i] + [replace(x, stamp_ns=x.stamp_ns + 2_000_000_000) for x in s[i:]]
            at[-1] = s[i - 1].stamp_ns + 1
            break
        elif kind == "missed heel strike":
            # the device's phase machine misses a heel strike: it stays in swing extension through
            # the next stance and swing (the load stays 0 for the detector), to the strike after
            k = i
            while not (s[k].phase == 0 and s[k - 1].phase == 3):
                k += 1
            at[-1] = s[k].stamp_ns
            e = k + 1
            while not (s[e].phase == 0 and s[e - 1].phase == 3):
                e += 1
            for m in range(k, e):
                s[m] = replace(s[m], phase=3, load=0.0)
            break
    return s, at


KINDS = ["drops", "single drops", "jitter", "duplicates", "reordered", "nan burst", "gap",
         "missed heel strike"]


@pytest.mark.parametrize("with_phase", [True, False], ids=["device-phase", "detected-phase"])
@pytest.mark.parametrize("kind", KINDS)
def test_a_damaged_stream_marks_every_damaged_cycle_and_no_valid_one_is_wrong(clean, kind, with_phase):
    stream, hz, reference = clean
    period_ns = 1e9 / hz
    rng = np.random.default_rng(KINDS.index(kind))
    damaged, at = _damage(stream, kind, rng, period_ns)
    if not with_phase:
        damaged, reference = _no_phase(damaged), _segment(_no_phase(stream), hz)
    ref = [(c.features, bool(c.invalid or c.failure), c.start_ns) for c in reference]
    if kind == "gap":  # the clean cycles after it, on the damaged stream's clock
        ref = [(f, bad, t + 2_000_000_000 if t >= at[0] else t) for f, bad, t in ref]
    cycles = _segment(damaged, hz)
    valid = 0
    for c in cycles:
        if c.invalid or c.failure:
            gait = c.failure == "timeout" or c.failure.startswith(("cycle of", "missing", "phase"))
            assert c.invalid or gait
            if c.invalid:
                assert np.all(c.features == 0)  # nothing to trust
            continue
        r = _match(c, ref, period_ns)
        assert r is not None and not r[1], f"{kind}: a valid cycle the clean stream does not have: {c}"
        err = np.abs(c.features - r[0])
        assert err[:, 0].max() <= PEAK_TOL and err[:, 1].max() <= DURATION_TOL, (kind, err)
        valid += 1
    for t in at:
        inside = [c for c in cycles if c.start_ns <= t < c.end_ns]
        assert all(c.invalid or c.failure for c in inside), f"{kind} at {t}: {inside}"
    if kind in ("single drops", "jitter"):
        assert valid >= len(reference) - 1  # within the limits nothing is lost
    elif kind != "drops":  # 10 % of the samples dropped at random leaves hardly a cycle valid
        assert valid >= 3  # the damage marks its own cycles, not the whole stream


def test_the_limits_name_the_field():
    with pytest.raises(ValueError, match="rate_hz"):
        StreamLimits(rate_hz=0)
    with pytest.raises(ValueError, match="max_missing"):
        StreamLimits(max_missing=1.5)
    with pytest.raises(ValueError, match="cycle_s"):
        StreamLimits(cycle_s=(1.0, 0.5))


def test_a_phase_outside_the_four_marks_the_cycle(clean):
    stream, hz, _ = clean
    s = list(stream)
    s[900] = replace(s[900], phase=7)
    cycles = _segment(s, hz)
    hit = [c for c in cycles if c.start_ns <= s[900].stamp_ns < c.end_ns]
    assert hit and all("phase outside" in c.invalid for c in hit)


def test_stamp_pairing_joins_each_state_with_its_partners_whatever_the_order():
    pair = StampPairing(window=3)
    out = []
    out += pair.load(2, 0.2)  # before its state
    out += pair.state(1, 0.1, 1.0)
    out += pair.state(2, 0.2, 2.0)
    assert out == []  # 1 waits for its load, 2 waits behind it
    out += pair.load(1, 0.1)
    assert [(s.stamp_ns, s.theta, s.omega, s.load, s.phase) for s in out] == [
        (1, 0.1, 1.0, 0.1, NO_PHASE), (2, 0.2, 2.0, 0.2, NO_PHASE)]
    out = []
    for k in range(3, 8):  # the load of 3 never comes
        out += pair.state(k, 0.0, 0.0)
        if k != 3:
            out += pair.load(k, 1.0)
    assert [o.stamp_ns for o in out] == [4, 5, 6, 7] and pair.dropped == 1
    both = StampPairing(window=3, load=True, phase=True)
    assert both.state(1, 0.1, 1.0) == [] and both.phase(1, 2) == []  # the load still missing
    (s,) = both.load(1, 0.5)
    assert (s.load, s.phase) == (0.5, 2)
    only = StampPairing(phase=True, load=False)
    only.phase(9, 1)
    (s,) = only.state(9, 0.1, 0.0)
    assert s.phase == 1 and math.isnan(s.load)
    with pytest.raises(ValueError, match="window"):
        StampPairing(window=0)
    with pytest.raises(ValueError, match="a load, a phase or both"):
        StampPairing(load=False, phase=False)


def test_a_sample_is_a_plain_record():
    s = KneeSample(1, 0.1, 0.0)
    assert s.phase == NO_PHASE and math.isnan(s.load)
