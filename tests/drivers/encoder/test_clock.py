"""Clock mapping: offset and drift from device stamps vs jittery arrival times."""

from __future__ import annotations

import random

import pytest

from drivers.encoder.clock import ClockMapper


def simulate(drift_ppm: float, offset_s: float, seconds: float, seed: int, spikes: bool):
    rng = random.Random(seed)
    for k in range(int(seconds * 100)):
        device_us = 5_000_000 + k * 10_000  # board up for 5 s already
        true_host_ns = int((device_us * 1000) * (1 + drift_ppm * 1e-6) + offset_s * 1e9)
        delay_ns = 4_200_000 + int(rng.expovariate(1 / 2e6))  # 4.2 ms on the wire + OS jitter
        if spikes and rng.random() < 0.05:
            delay_ns += rng.randint(20_000_000, 200_000_000)  # WiFi retransmissions, bursts
        yield device_us, true_host_ns, true_host_ns + delay_ns


@pytest.mark.parametrize("drift_ppm", [-80.0, 0.0, 35.0])
def test_mapping_recovers_offset_and_drift_under_jitter_and_bursts(drift_ppm: float) -> None:
    mapper = ClockMapper(latency_ns=4_200_000)
    truth = []
    for device_us, true_ns, arrival_ns in simulate(drift_ppm, 1.7e9, 30.0, seed=3, spikes=True):
        mapper.add(device_us, arrival_ns)
        truth.append((device_us, true_ns))
    errors_ms = [abs(mapper.to_host_ns(d) - t) / 1e6 for d, t in truth[-500:]]
    assert max(errors_ms) < 0.5  # the raw arrivals are off by 4 to 200 ms
    assert mapper.estimate().drift_ppm == pytest.approx(drift_ppm, abs=5.0)


def test_first_samples_map_to_the_earliest_arrival_and_reset_forgets() -> None:
    mapper = ClockMapper()
    with pytest.raises(ValueError, match="no samples"):
        mapper.to_host_ns(0)
    mapper.add(1000, 9_000_000)
    mapper.add(2000, 5_000_000)  # arrived sooner relative to its stamp: the envelope
    assert mapper.to_host_ns(2000) == 5_000_000
    mapper.reset()
    assert mapper.estimate() is None


def test_mapped_stamps_are_monotonic_for_monotonic_device_time() -> None:
    mapper = ClockMapper(block=10)
    stamps = []
    for device_us, _, arrival_ns in simulate(50.0, 0.0, 10.0, seed=7, spikes=True):
        mapper.add(device_us, arrival_ns)
        stamps.append(mapper.to_host_ns(device_us))
    # Once the first second has filled a few blocks, a stamp mapped on arrival moves with device
    # time: steps stay within 1 ms of the 10 ms sample period, whatever the arrival bursts.
    steps = [b - a for a, b in zip(stamps[100:], stamps[101:])]
    assert min(steps) > 9_000_000 and max(steps) < 11_000_000
