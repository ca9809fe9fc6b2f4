"""EKF accuracy with the paper's state noise and robustness to outliers / disorder."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dmrac import rotations as rot
from dmrac.companion.config import EstimatorConfig
from dmrac.companion.estimator import Ekf
from dmrac.companion.telemetry import AttitudeSample, ImuSample, PositionSample
from tests.companion.synthetic import streams

PAPER_STD = 0.1  # variance 0.01 on attitude, rates, position, velocity
NOISE = dict(attitude=PAPER_STD, gyro=PAPER_STD, position=PAPER_STD, velocity=PAPER_STD, accel=0.05)
CFG = EstimatorConfig(
    attitude_rad=PAPER_STD,
    gyro_rad_s=PAPER_STD,
    position_m=PAPER_STD,
    velocity_m_s=PAPER_STD,
    accel_m_s2=0.05,
)


def rms(a) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def fly_filter(frames, ekf, skip_s=5.0, shuffle_rng=None):
    """Feed each frame's samples (optionally shuffled), estimate at the frame; RMS errors."""
    est_att, raw_att, est_vel, raw_vel = [], [], [], []
    for (_, v, eta, _), samples, att, eta_m in frames:
        batch = samples + [att]
        if shuffle_rng is not None:
            shuffle_rng.shuffle(batch)
        for s in batch:
            ekf.push(s)
        st = ekf.estimate(att.t_s)
        assert st is None or np.all(np.isfinite(st.std))
        if st is None or att.t_s < skip_s:
            continue
        pos = next(s for s in samples if isinstance(s, PositionSample))
        est_att.append(rot.wrap_pi(st.euler_rad - eta))
        raw_att.append(rot.wrap_pi(eta_m - eta))
        est_vel.append(st.velocity_m_s - v)
        raw_vel.append(pos.velocity_m_s - v)
    return rms(est_att), rms(raw_att), rms(est_vel), rms(raw_vel)


def test_paper_noise_attitude_and_velocity_at_least_twice_better_than_raw():
    e_att, r_att, e_vel, r_vel = fly_filter(streams(30.0, NOISE, seed=1), Ekf(CFG))
    print(
        f"attitude rms {e_att:.4f} vs raw {r_att:.4f} ({r_att / e_att:.1f}x); "
        f"velocity rms {e_vel:.4f} vs raw {r_vel:.4f} ({r_vel / e_vel:.1f}x)"
    )
    assert r_att / e_att >= 2.0
    assert r_vel / e_vel >= 2.0


def _delay(frames, rng, fraction):
    """Deliver ``fraction`` of the IMU samples with the next frame (after newer ones)."""
    out, carried, n_late = [], [], 0
    for truth, samples, att, eta_m in frames:
        keep = list(carried)
        carried = []
        for s in samples:
            if not isinstance(s, PositionSample) and rng.random() < fraction:
                carried.append(s)
                n_late += 1
            else:
                keep.append(s)
        out.append((truth, keep, att, eta_m))
    return out, n_late


def _corrupt(frames, rng, fraction):
    """Replace ``fraction`` of position and attitude samples by gross outliers."""
    out, n_bad = [], 0
    for truth, samples, att, eta_m in frames:
        new = []
        for s in samples:
            if isinstance(s, PositionSample) and rng.random() < fraction:
                s = dataclasses.replace(s, position_m=s.position_m + rng.normal(0, 5.0, 3))
                n_bad += 1
            new.append(s)
        if rng.random() < fraction:
            q = rot.euler_to_quaternion(*(eta_m + rng.normal(0, 1.5, 3)))
            att = dataclasses.replace(att, q_wxyz=q)
            n_bad += 1
        out.append((truth, new, att, eta_m))
    return out, n_bad


def test_outliers_and_disorder_are_gated_and_the_estimate_stays_good():
    rng = np.random.default_rng(7)
    frames, n_bad = _corrupt(streams(30.0, NOISE, seed=2), rng, 0.05)
    frames, n_late = _delay(frames, rng, 0.05)
    ekf = Ekf(CFG)
    e_att, r_att, e_vel, r_vel = fly_filter(frames, ekf, shuffle_rng=rng)
    c = ekf.counters
    gated = sum(c.gated.values())
    print(
        f"outliers {n_bad}, gated {c.gated}, late {c.late}, resets {c.resets}; "
        f"attitude {e_att:.4f} velocity {e_vel:.4f}"
    )
    assert gated >= 0.8 * n_bad
    assert c.resets == 0
    assert 0 < c.late <= n_late  # a sample stamped at the last frame time is still in order
    assert r_att / e_att >= 2.0 and r_vel / e_vel >= 2.0


def test_late_non_finite_samples_are_rejected_and_counted():
    ekf = Ekf(CFG)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    z = np.zeros(3)
    ekf.push(AttitudeSample(1.0, 1000, q, z))
    ekf.push(PositionSample(1.0, np.array([0.0, 0.0, -1.0]), z))
    assert ekf.estimate(1.0) is not None
    ekf.push(PositionSample(0.5, np.array([9.0, 9.0, 9.0]), z))  # older than the filter
    ekf.push(PositionSample(1.02, np.array([np.nan, 0.0, 0.0]), z))
    ekf.push(AttitudeSample(1.02, 1020, np.array([np.inf, 0.0, 0.0, 0.0]), z))
    ekf.push(AttitudeSample(1.02, 1020, np.zeros(4), z))
    st = ekf.estimate(1.02)
    assert ekf.counters.late == 1
    assert ekf.counters.non_finite == 3
    assert np.allclose(st.position_m, [0.0, 0.0, -1.0], atol=0.05)


def feed(ekf, frames):
    """Push each frame's samples and estimate at the frame; the estimates (None or state)."""
    out = []
    for _, samples, att, _ in frames:
        for s in samples + [att]:
            ekf.push(s)
        out.append(ekf.estimate(att.t_s))
    return out


def test_a_gap_below_the_bound_is_predicted_with_the_covariance_grown():
    frames = streams(4.0, NOISE, seed=3)
    ekf = Ekf(CFG)
    before = feed(ekf, frames[:100])[-1]  # 2 s
    after = feed(ekf, frames[115:116])[-1]  # 0.3 s without a sample, then one frame
    assert after is not None
    assert ekf.counters.gaps == 2 and ekf.counters.gap_resets == 0  # attitude and position
    assert ekf.counters.longest_gap_s == pytest.approx(0.32)
    # the prediction to the frame before its samples are fused: wider than at 2 s
    ekf2 = Ekf(CFG)
    feed(ekf2, frames[:100])
    predicted = ekf2.estimate(frames[115][2].t_s)
    assert np.all(predicted.std[:6] > before.std[:6])


def test_a_gap_beyond_the_bound_ends_the_estimate_until_attitude_and_position_return():
    frames = streams(4.0, NOISE, seed=4)
    ekf = Ekf(CFG)
    assert feed(ekf, frames[:100])[-1] is not None
    gap_frame = frames[130]  # 0.62 s later (max_gap_s 0.5)
    _, samples, att, _ = gap_frame
    assert ekf.estimate(att.t_s) is None  # predicting that far is refused
    assert ekf.counters.gap_resets == 1 and ekf.counters.longest_gap_s > CFG.max_gap_s
    for s in [x for x in samples if not isinstance(x, PositionSample)] + [att]:
        ekf.push(s)
    assert ekf.estimate(att.t_s) is None  # attitude alone is no estimate
    assert feed(ekf, frames[131:133])[-1] is not None  # with a position it is one again
    # a position stream that stops alone ends it too, whatever the attitude does
    ekf = Ekf(CFG)
    feed(ekf, frames[:100])
    for _, samples, att, _ in frames[100:140]:
        for s in [x for x in samples if not isinstance(x, PositionSample)] + [att]:
            ekf.push(s)
        last = ekf.estimate(att.t_s)
    assert last is None and ekf.counters.gap_resets == 1


def _velocity_offset(frames, amplitude_m_s=0.4, w_rad_s=0.3):
    """The published velocity off from the velocity the published position moves with by
    a slow offset (PX4 SIH's LOCAL_POSITION_NED: 0.36 m/s RMS east for seconds at a time),
    the position itself right."""
    out = []
    for truth_t, samples, att, eta_m in frames:
        shifted = []
        for s in samples:
            if isinstance(s, PositionSample):
                offset = amplitude_m_s * np.array([0.5, 1.0, 0.0]) * np.sin(w_rad_s * s.t_s)
                s = dataclasses.replace(s, velocity_m_s=s.velocity_m_s + offset)
            shifted.append(s)
        out.append((truth_t, shifted, att, eta_m))
    return out


def test_an_offset_in_the_published_velocity_is_estimated_from_the_position():
    noise = dict(attitude=0.005, gyro=0.005, position=0.02, velocity=0.02, accel=0.05)
    frames = _velocity_offset(streams(40.0, noise, seed=3))
    errors = {}
    for density in (0.0, EstimatorConfig().velocity_bias_m_s):
        ekf = Ekf(EstimatorConfig(velocity_bias_m_s=density))
        _, _, errors[density], raw = fly_filter(frames, ekf, skip_s=10.0)
        assert sum(ekf.counters.gated.values()) < 0.05 * sum(ekf.counters.fused.values())
    without, with_bias = errors.values()
    assert raw > 0.15  # the offset is there in what is measured
    assert without > 0.6 * raw  # without b_v the filter believes the published velocity
    assert with_bias < 0.25 * raw, errors  # with it, the velocity comes from the position


def _impact(frames, at_s=20.0, accel_m_s2=(0.0, 0.0, -100.0)):
    """One accelerometer sample of a touchdown's impact (PX4 SIH: -72 and -123 m/s^2 in z,
    one 20 ms sample), the rest of the streams unchanged."""
    out, done = [], False
    for truth_t, samples, att, eta_m in frames:
        shifted = []
        for s in samples:
            if not done and isinstance(s, ImuSample) and s.t_s >= at_s:
                s = dataclasses.replace(s, accel_m_s2=s.accel_m_s2 + np.array(accel_m_s2))
                done = True
            shifted.append(s)
        out.append((truth_t, shifted, att, eta_m))
    return out


def test_one_accelerometer_spike_is_not_held_as_the_input():
    noise = dict(attitude=0.005, gyro=0.005, position=0.02, velocity=0.02, accel=0.05)
    frames = _impact(streams(30.0, noise, seed=4, imu_hz=50, frame_hz=50))
    held = Ekf(EstimatorConfig(accel_spike_m_s2=1e4))  # every sample held
    fly_filter(frames, held)
    assert held.counters.gated["position"] > 0  # 2 m/s the estimate did not have
    ekf = Ekf(EstimatorConfig())
    _, _, e_vel, _ = fly_filter(frames, ekf)
    assert ekf.counters.gated["accel"] == 1
    assert ekf.counters.gated["position"] == 0 and ekf.counters.resets == 0
    assert e_vel < 0.05
