"""Tests of plant_sim.batch: a BatchSimulator against the PlantSimulators it was built from, to the bit."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import pytest

from plant_sim import (
    Fopdt,
    PiecewiseLinear,
    PlantModel,
    PlantSimulator,
    PlantState,
    RampDisturbance,
    Sopdt,
    StepDisturbance,
    TransferFunction,
)
from plant_sim.batch import BatchSimulator
from plant_sim.effects import NoiseStream

TS_S = 0.5

# Dead times in samples of TS_S: none, whole samples, fractions of one, and 0.3 s, which is a float's
# hair off 0.6 samples.
DEAD_TIMES_S = (0.0, 0.5, 3.0, 0.2, 1.3, 0.3, 7.75)

SHAPES = (
    PiecewiseLinear(((0.0, 0.0), (1.0, 2.0))),
    PiecewiseLinear(((-1.0, -0.5), (0.0, 0.0), (0.5, 0.9), (2.0, 1.2))),
    PiecewiseLinear(((-0.2, 0.0), (0.2, 0.0), (1.0, 0.8))),  # a dead band
)


def _model(rng: np.random.Generator) -> PlantModel:  # noqa: PLR0911 (one return a kind)
    """A plant of 0 to 3 states: FOPDT, SOPDT, biproper or strictly proper TF, static gain."""
    theta = float(rng.choice(DEAD_TIMES_S))
    k = float(rng.uniform(0.5, 3.0) * rng.choice((-1.0, 1.0)))
    tau = float(rng.uniform(1.0, 20.0))
    kind = int(rng.integers(7))
    if kind == 0:
        return Fopdt(k, tau, theta)
    if kind == 1:
        return Sopdt(k, tau, None if rng.random() < 0.3 else float(rng.uniform(0.5, 10.0)), theta)
    if kind == 2:  # biproper: (2s + 1)/(s + 1) scaled
        return TransferFunction((2.0 * k, k), (tau, 1.0), theta)
    if kind == 3:  # biproper second order with a leading zero: (0s^2 +) 3s + 1 over (s+1)(2s+1)
        return TransferFunction((0.0, 3.0, 1.0), (2.0 * tau, 3.0 * tau, 1.0), theta)
    if kind == 4:
        return TransferFunction((k,), (1.0, 3.0, 3.0, 1.0), theta)
    if kind == 5:
        return TransferFunction((k,), (tau, 1.0, 0.0), theta)  # integrating: starts at u0 = 0
    return TransferFunction((k,), (2.0,), theta)


def _disturbances(rng: np.random.Generator) -> list[StepDisturbance | RampDisturbance]:
    out: list[StepDisturbance | RampDisturbance] = []
    for _ in range(int(rng.integers(3))):
        t_s = float(rng.choice((0.0, 0.3, 10.0, rng.uniform(0.0, 100.0))))
        if rng.random() < 0.5:
            out.append(StepDisturbance(t_s, float(rng.normal())))
        else:
            end = None if rng.random() < 0.5 else t_s + float(rng.uniform(0.0, 50.0))
            out.append(RampDisturbance(t_s, float(rng.normal(scale=0.05)), end))
    return out


def _random_sims(seed: int, size: int) -> list[PlantSimulator]:
    """``size`` simulators mixing every feature the batch must reproduce."""
    rng = np.random.default_rng(seed)
    sims = []
    for i in range(size):
        model = _model(rng)
        sims.append(
            PlantSimulator(
                model,
                TS_S,
                u0=0.0 if model.is_integrating else float(rng.normal()),
                y_offset=float(rng.choice((0.0, rng.normal()))),
                measurement_noise_std=float(rng.choice((0.0, 0.01, 0.3))),
                actuator_noise_std=float(rng.choice((0.0, 0.02, 0.5))),
                disturbances=_disturbances(rng),
                input_nonlinearity=None if rng.random() < 0.5 else SHAPES[int(rng.integers(len(SHAPES)))],
                seed=seed * 1000 + i,
            )
        )
    return sims


def _inputs(seed: int, samples: int, size: int) -> np.ndarray:
    """Random inputs with a few NaN and ±inf among them."""
    rng = np.random.default_rng(seed + 7)
    u = rng.normal(scale=1.5, size=(samples, size))
    bad = rng.random((samples, size)) < 0.03
    u[bad] = rng.choice((math.nan, math.inf, -math.inf), size=int(bad.sum()))
    return u


def _bits(y: np.ndarray) -> np.ndarray:
    """The IEEE bit patterns: stricter than ==, which calls -0.0 and 0.0 equal."""
    return np.ascontiguousarray(y, dtype=float).view(np.uint64)


def _run(
    batch: BatchSimulator, sims: Sequence[PlantSimulator], u: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The outputs of the batch and of the simulators themselves on the same inputs, (samples, B) each."""
    y_batch = np.empty_like(u)
    y_sims = np.empty_like(u)
    for k, row in enumerate(u):
        y_batch[k] = batch.measure()
        y_sims[k] = [s.measure() for s in sims]
        batch.apply(row)
        for s, v in zip(sims, row.tolist(), strict=True):
            s.apply(v)
        batch.advance()
        for s in sims:
            s.advance()
    return y_batch, y_sims


def _differing(y_batch: np.ndarray, y_sims: np.ndarray) -> list[int]:
    """The cases whose outputs differ in any bit at any sample."""
    return sorted(set(np.nonzero(_bits(y_batch) != _bits(y_sims))[1].tolist()))


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_random_batch_is_bit_identical(seed: int) -> None:
    """Mixed orders, dead times, noises, disturbances, nonlinearities, bad inputs: every output to the bit."""
    sims = _random_sims(seed, 24)
    batch = BatchSimulator(sims)
    u = _inputs(seed, 300, len(sims))
    y_batch, y_sims = _run(batch, sims, u)
    assert (y_batch == y_sims).all()
    assert _differing(y_batch, y_sims) == []
    assert batch.rejected_input_count.tolist() == [s.rejected_input_count for s in sims]
    assert batch.rejected_input_count.sum() > 0
    for i, s in enumerate(sims):
        assert batch.snapshot(i) == s.snapshot(), i


@pytest.mark.parametrize("chunk", [1, 37, 256, 300])
def test_chunk_boundaries_keep_the_sequences(chunk: int) -> None:
    """Noise and disturbances drawn ahead in chunks of any length, across blocks of 256: nothing changes."""
    sims = _random_sims(11, 12)
    batch = BatchSimulator(sims, chunk_samples=chunk)
    u = _inputs(11, 700, len(sims))
    y_batch, y_sims = _run(batch, sims, u)
    assert _differing(y_batch, y_sims) == []
    for i, s in enumerate(sims):
        assert batch.snapshot(i) == s.snapshot(), i


def test_the_comparison_notices_a_few_ulps_in_one_case() -> None:
    """The harness can fail: one case's gain four ulps off is seen in that case and in no other."""
    sims = _random_sims(5, 8)
    twin = _random_sims(5, 8)
    model = Fopdt(2.8, 36.0, 10.0)
    nudged = dataclasses.replace(model, k=model.k * (1.0 + 2.0**-50))
    sims[3] = PlantSimulator(model, TS_S, u0=0.5, actuator_noise_std=0.01, seed=5003)
    twin[3] = PlantSimulator(nudged, TS_S, u0=0.5, actuator_noise_std=0.01, seed=5003)
    assert not np.array_equal(twin[3].plant.c, sims[3].plant.c)
    y_batch, y_sims = _run(BatchSimulator(twin), sims, _inputs(5, 200, len(sims)))
    assert _differing(y_batch, y_sims) == [3]


def test_signed_zeros_survive_the_padding() -> None:
    """A first-order state of -0.0 padded to three states stays -0.0, which +0.0 padding would lose.

    (The measurement never shows it: adding the disturbance sum, 0.0 at the least, makes it +0.0.)
    """
    zero = PlantSimulator(Fopdt(1.0, 5.0, 3.0), TS_S)
    snap = zero.snapshot()
    history = (-0.0,) * len(snap.plant.u_history)
    zero.restore(dataclasses.replace(snap, plant=PlantState(x=(-0.0,), u_history=history)))
    third = PlantSimulator(TransferFunction((1.0,), (1.0, 3.0, 3.0, 1.0)), TS_S, u0=1.0)
    sims = [zero, third]
    batch = BatchSimulator(sims)
    _run(batch, sims, np.full((3, 2), 1.0))
    (x,) = sims[0].snapshot().plant.x
    assert math.copysign(1.0, x) == -1.0
    assert _bits(np.array(batch.snapshot(0).plant.x)).tolist() == _bits(np.array([x])).tolist()


def test_inputs_on_the_breakpoints() -> None:
    """Inputs exactly on, between and beyond the breakpoints of the nonlinearity, without noise."""
    points = sorted({x for f in SHAPES for x, _ in f.points})
    u_values = [*points, *(np.nextafter(points, math.inf)), *(np.nextafter(points, -math.inf)), -5.0, 7.0]
    sims = [
        PlantSimulator(TransferFunction((1.0, 0.5), (1.0, 1.0), theta), TS_S, input_nonlinearity=f)
        for f in (*SHAPES, None)
        for theta in (0.0, 0.7)
    ]
    u = np.repeat(np.array(u_values, dtype=float)[:, None], len(sims), axis=1)
    y_batch, y_sims = _run(BatchSimulator(sims), sims, u)
    assert _differing(y_batch, y_sims) == []


def test_simulators_mid_run_and_with_pending_steps() -> None:
    """Simulators at different samples, with steps added, noise changed, inputs refused before the batch."""
    sims = _random_sims(21, 6)
    rng = np.random.default_rng(0)
    for i, s in enumerate(sims):
        for _ in range(17 * i):
            s.measure()
            s.apply(float(rng.normal()))
            s.advance()
        s.apply(math.nan)
        s.apply(float(rng.normal()))  # mid-sample: the batch starts with this input held
    sims[1].add_output_step(0.25)
    sims[2].set_noise_std(measurement=0.0, actuator=0.1)
    sims[4].set_noise_std(measurement=0.2)
    batch = BatchSimulator(sims)
    assert batch.k.tolist() == [s.k for s in sims]
    assert [batch.snapshot(i) for i in range(len(sims))] == [s.snapshot() for s in sims]
    y_batch, y_sims = _run(batch, sims, _inputs(21, 200, len(sims)))
    assert _differing(y_batch, y_sims) == []
    assert batch.k.tolist() == [s.k for s in sims]
    for i, s in enumerate(sims):
        assert batch.snapshot(i) == s.snapshot(), i


def test_snapshot_carries_a_case_on_alone() -> None:
    """A simulator restored from the batch's snapshot mid-run goes on as its twin that ran alone."""
    sims = _random_sims(31, 5)
    twins = _random_sims(31, 5)
    batch = BatchSimulator(sims)
    u = _inputs(31, 120, len(sims))
    _run(batch, twins, u[:60])
    carried = _random_sims(31, 5)
    for i, c in enumerate(carried):
        c.restore(batch.snapshot(i))
    _, y_carried = _run(batch, carried, u[60:])
    _, y_twins = _run(BatchSimulator(twins), twins, u[60:])
    assert _differing(y_carried, y_twins) == []


def test_the_batch_leaves_its_simulators_alone() -> None:
    """Building and running a batch changes none of the simulators it was built from."""
    sims = _random_sims(41, 5)
    before = [s.snapshot() for s in sims]
    batch = BatchSimulator(sims)
    for row in _inputs(41, 50, len(sims)):
        batch.measure()
        batch.apply(row)
        batch.advance()
    assert [s.snapshot() for s in sims] == before


def test_higher_orders_agree_to_rounding() -> None:
    """Order > 3 (a matrix product and fsum in the scalar plant) agrees to rounding; the others stay exact."""
    high = [
        PlantSimulator(TransferFunction((1.0,), (1.0, 4.0, 6.0, 4.0, 1.0), 1.5), TS_S, u0=0.5, seed=1),
        PlantSimulator(
            TransferFunction((1.0, 2.0), (1.0, 5.0, 10.0, 10.0, 5.0, 1.0), 0.2),
            TS_S,
            measurement_noise_std=0.01,
            seed=2,
        ),
    ]
    sims = [*high, *_random_sims(51, 6)]
    y_batch, y_sims = _run(BatchSimulator(sims), sims, _inputs(51, 300, len(sims)))
    np.testing.assert_allclose(y_batch[:, :2], y_sims[:, :2], rtol=1e-12, atol=1e-12)
    assert [i for i in _differing(y_batch, y_sims) if i >= 2] == []


def test_one_case_and_no_dead_time_anywhere() -> None:
    """A batch of one, and a batch without any dead time (every output reads the input being applied)."""
    for models in ([Fopdt(2.0, 10.0, 1.2)], [TransferFunction((2.0, 1.0), (1.0, 1.0)), Fopdt(1.0, 3.0)]):
        sims = [PlantSimulator(m, TS_S, actuator_noise_std=0.1, seed=i) for i, m in enumerate(models)]
        y_batch, y_sims = _run(BatchSimulator(sims), sims, _inputs(61, 100, len(sims)))
        assert _differing(y_batch, y_sims) == []


def test_static_gains_only() -> None:
    """A batch whose plants have no states at all."""
    sims = [PlantSimulator(TransferFunction((3.0,), (2.0,), th), TS_S, seed=2) for th in (0.0, 1.0, 0.7)]
    y_batch, y_sims = _run(BatchSimulator(sims), sims, _inputs(71, 50, len(sims)))
    assert _differing(y_batch, y_sims) == []


def test_bad_construction_and_inputs() -> None:
    """No simulators, mixed sample times, a bad chunk or a wrongly shaped input raise ValueError."""
    with pytest.raises(ValueError, match="at least one"):
        BatchSimulator([])
    with pytest.raises(ValueError, match="ts_s"):
        BatchSimulator([PlantSimulator(Fopdt(1.0, 2.0), 1.0), PlantSimulator(Fopdt(1.0, 2.0), 0.5)])
    with pytest.raises(ValueError, match="chunk_samples"):
        BatchSimulator([PlantSimulator(Fopdt(1.0, 2.0), 1.0)], chunk_samples=0)
    batch = BatchSimulator([PlantSimulator(Fopdt(1.0, 2.0), 1.0)] * 2)
    assert batch.size == 2
    assert batch.ts_s == 1.0
    with pytest.raises(ValueError, match="shape"):
        batch.apply(np.zeros(3))


@pytest.mark.parametrize("count", [0, 1, 255, 256, 257, 1000])
@pytest.mark.parametrize("already", [0, 1, 200, 256])
def test_draw_many_is_draw_repeated(count: int, already: int) -> None:
    """draw_many(n) gives the values of n draw() calls and leaves the stream in the same state."""
    one = NoiseStream(np.random.default_rng(9), 0.3)
    many = NoiseStream(np.random.default_rng(9), 0.3)
    for _ in range(already):
        one.draw()
        many.draw()
    expected = [one.draw() for _ in range(count)]
    got = many.draw_many(count)
    assert _bits(got).tolist() == _bits(np.array(expected)).tolist()
    assert many.snapshot() == one.snapshot()
    assert many.draw() == one.draw()
    with pytest.raises(ValueError, match="count"):
        many.draw_many(-1)


def test_values_at_is_value_at() -> None:
    """The vectorised disturbances equal the scalar ones at every sample time, on and off the grid."""
    times = np.arange(0, 400).astype(float) * 0.1
    for d in (
        StepDisturbance(0.3, 1.5),
        StepDisturbance(0.0, -2.0),
        StepDisturbance(12.34, 0.1),
        RampDisturbance(0.3, -0.7),
        RampDisturbance(1.0, 0.2, 3.3),
        RampDisturbance(2.0, 0.5, 2.0),
    ):
        expected = np.array([d.value_at(t) for t in times.tolist()])
        assert _bits(d.values_at(times)).tolist() == _bits(expected).tolist(), d
