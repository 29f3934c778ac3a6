"""Tests of plant_sim: sampled responses against closed forms, timing, noise, disturbances, state."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import plant_sim
from plant_sim import (
    DiscretePlant,
    Fopdt,
    PiecewiseLinear,
    PlantModel,
    PlantSimulator,
    RampDisturbance,
    Sopdt,
    StepDisturbance,
    TransferFunction,
    split_dead_time,
)

# -- closed-form unit step responses of the delay-free parts, t >= 0 -----------------------------------


def _fopdt_step(k: float, tau: float) -> Callable[[float], float]:
    return lambda t: k * (1.0 - math.exp(-t / tau))


def _sopdt_equal_step(k: float, tau: float) -> Callable[[float], float]:
    return lambda t: k * (1.0 - (1.0 + t / tau) * math.exp(-t / tau))


def _sopdt_distinct_step(k: float, tau1: float, tau2: float) -> Callable[[float], float]:
    return lambda t: k * (1.0 - (tau1 * math.exp(-t / tau1) - tau2 * math.exp(-t / tau2)) / (tau1 - tau2))


def _lag_chain_step(order: int) -> Callable[[float], float]:
    """Step response of 1/(s+1)^order: 1 - e^{-t} sum_{j<order} t^j/j!."""
    return lambda t: 1.0 - math.exp(-t) * sum(t**j / math.factorial(j) for j in range(order))


# (model without dead time, closed-form step response); each is re-run with several dead times.
CASES: dict[str, tuple[PlantModel, Callable[[float], float]]] = {
    "fopdt": (Fopdt(k=2.5, tau_s=7.0), _fopdt_step(2.5, 7.0)),
    "sopdt-equal": (Sopdt(k=1.5, tau_s=4.0), _sopdt_equal_step(1.5, 4.0)),
    "sopdt-distinct": (Sopdt(k=-0.8, tau_s=3.0, tau2_s=8.0), _sopdt_distinct_step(-0.8, 3.0, 8.0)),
    # (2s+1)/(s+1) = 2 - 1/(s+1): biproper, so the output jumps by D = 2 when the input arrives.
    "tf-biproper": (TransferFunction((2.0, 1.0), (1.0, 1.0)), lambda t: 1.0 + math.exp(-t)),
    # (3s+1)/((s+1)(2s+1)) = 2/(s+1) - 1/(2s+1); the leading zero in num must be accepted.
    "tf-zero": (
        TransferFunction((0.0, 3.0, 1.0), (2.0, 3.0, 1.0)),
        lambda t: 1.0 - 2.0 * math.exp(-t) + math.exp(-t / 2.0),
    ),
    "tf-order3": (TransferFunction((1.0,), (1.0, 3.0, 3.0, 1.0)), _lag_chain_step(3)),
    "tf-order4": (TransferFunction((1.0,), (1.0, 4.0, 6.0, 4.0, 1.0)), _lag_chain_step(4)),
    "tf-integrator": (TransferFunction((0.5,), (1.0, 0.0)), lambda t: 0.5 * t),
    "tf-static": (TransferFunction((3.0,), (2.0,)), lambda t: 1.5),
}

# (theta_s, ts_s): none, whole samples, fractional samples, and a multiple that is inexact in binary.
DEAD_TIMES = [(0.0, 1.0), (10.0, 1.0), (3.4, 1.0), (2.3, 0.5), (0.3, 0.1), (0.75, 0.4)]


def _with_dead_time(model: PlantModel, theta_s: float) -> PlantModel:
    if isinstance(model, Fopdt):
        return Fopdt(model.k, model.tau_s, theta_s)
    if isinstance(model, Sopdt):
        return Sopdt(model.k, model.tau_s, model.tau2_s, theta_s)
    return TransferFunction(model.num, model.den, theta_s)


def _reference(step: Callable[[float], float], theta_s: float, ts_s: float, n: int) -> list[float]:
    out = []
    for i in range(n):
        t = i * ts_s - theta_s
        # On-grid dead times are computed with rounding; the response is right-continuous at t = 0.
        if abs(t) < 1e-9 * ts_s:
            t = 0.0
        out.append(step(t) if t >= 0.0 else 0.0)
    return out


def _sampled_step(plant: DiscretePlant, n: int, u: float = 1.0) -> list[float]:
    ys = []
    for _ in range(n):
        ys.append(plant.output(u))
        plant.advance(u)
    return ys


@pytest.mark.parametrize(("theta_s", "ts_s"), DEAD_TIMES)
@pytest.mark.parametrize("case", list(CASES))
def test_step_response_matches_closed_form(case: str, theta_s: float, ts_s: float) -> None:
    """The sampled unit step response equals the continuous one at t = i*Ts, fractional dead time too."""
    base, step = CASES[case]
    n = int(40.0 / ts_s)
    plant = DiscretePlant(_with_dead_time(base, theta_s), ts_s)
    got = np.array(_sampled_step(plant, n))
    want = np.array(_reference(step, theta_s, ts_s, n))
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    tau_s=st.floats(0.2, 50.0),
    theta_s=st.floats(0.0, 20.0),
    ts_s=st.floats(0.05, 3.0),
)
def test_fopdt_step_response_any_dead_time(tau_s: float, theta_s: float, ts_s: float) -> None:
    """For any tau, theta and Ts the sampled FOPDT step response is exact."""
    n = 60
    plant = DiscretePlant(Fopdt(k=1.7, tau_s=tau_s, theta_s=theta_s), ts_s)
    got = _sampled_step(plant, n)
    want = _reference(_fopdt_step(1.7, tau_s), theta_s, ts_s, n)
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-9)


def test_timing_convention_integer_dead_time() -> None:
    """theta = 10 s, Ts = 1 s: a step applied at k = 0 gives y(0..10) = 0 and y(11) = k(1 - e^{-Ts/tau})."""
    plant = DiscretePlant(Fopdt(k=2.0, tau_s=5.0, theta_s=10.0), 1.0)
    ys = _sampled_step(plant, 12)
    assert ys[:11] == [0.0] * 11
    assert ys[11] == pytest.approx(2.0 * (1.0 - math.exp(-1.0 / 5.0)), rel=1e-12)


def test_timing_convention_through_simulator() -> None:
    """The simulator's measure-apply-advance scan sees the same first nonzero sample."""
    sim = PlantSimulator(Fopdt(k=2.0, tau_s=5.0, theta_s=10.0), 1.0)
    ys = []
    for _ in range(12):
        ys.append(sim.measure())
        sim.apply(1.0)
        sim.advance()
    assert ys[:11] == [0.0] * 11
    assert ys[11] > 0.0
    assert sim.k == 12
    assert sim.t_s == 12.0


def test_input_before_the_step_is_not_seen() -> None:
    """Only u(k-d-1) and u(k-d) enter, so an input change at k = 5 first shows at k = 5 + d + 1."""
    plant = DiscretePlant(Fopdt(k=1.0, tau_s=2.0, theta_s=3.0), 1.0)
    ys = []
    for i in range(12):
        u = 1.0 if i >= 5 else 0.0
        ys.append(plant.output(u))
        plant.advance(u)
    assert ys[:9] == [0.0] * 9
    assert ys[9] > 0.0


@pytest.mark.parametrize(
    ("theta_s", "ts_s", "expected"),
    [(0.0, 1.0, (0, 0.0)), (10.0, 1.0, (10, 0.0)), (0.3, 0.1, (3, 0.0)), (2.3, 0.5, (4, 0.6))],
)
def test_split_dead_time(theta_s: float, ts_s: float, expected: tuple[int, float]) -> None:
    """theta = (d + eps) Ts, with multiples that are inexact in binary snapped to eps = 0."""
    d, eps = split_dead_time(theta_s, ts_s)
    assert d == expected[0]
    assert eps == pytest.approx(expected[1], abs=1e-12)


def test_fractional_dead_time_matrices() -> None:
    """B1 + B2 is the ordinary ZOH input matrix; B1 vanishes for whole-sample dead times."""
    model = Sopdt(k=1.0, tau_s=2.0, tau2_s=5.0, theta_s=3.4)
    frac = DiscretePlant(model, 1.0)
    whole = DiscretePlant(Sopdt(k=1.0, tau_s=2.0, tau2_s=5.0, theta_s=3.0), 1.0)
    assert (frac.delay_samples, whole.delay_samples) == (3, 3)
    assert frac.delay_fraction == pytest.approx(0.4)
    np.testing.assert_allclose(frac.b1 + frac.b2, whole.b2, rtol=1e-12, atol=1e-15)
    assert np.all(whole.b1 == 0.0)
    np.testing.assert_array_equal(frac.ad, whole.ad)


# -- against scipy: the realisation and the exponential plant_sim took from it before issue 10 ---------

# Every kind and shape: lags, fractional and zero dead times, a negative and a biproper TF, leading
# zeros, an integrator, a static gain, four states (the numpy variant), light damping, and a stiff
# plant (time constants 0.0033 s and 150 s) whose Van Loan matrix needs ten squarings.
SCIPY_CASES: list[tuple[PlantModel, float]] = [
    (Fopdt(2.8, 36.0, 10.0), 1.0),
    (Fopdt(-0.7, 0.05, 0.0), 0.5),
    (Fopdt(3.0, 5000.0, 2.2), 0.1),
    (Sopdt(1.5, 20.0, 8.0, 2.5), 1.0),
    (Sopdt(2.0, 0.3, 30.0, 7.7), 0.2),
    (Sopdt(1.0, 10.0, None, 0.0), 1.0),
    (TransferFunction((0.5, 1.0), (12.0, 7.0, 1.0), 0.4), 1.0),
    (TransferFunction((1.0, 3.0, 3.0), (-1.0, -2.0, -1.0), 1.5), 1.0),
    (TransferFunction((0.0, 0.0, 1.0), (5.0, 1.0, 0.0)), 1.0),
    (TransferFunction((4.0,), (2.0,), 3.0), 1.0),
    (TransferFunction((1.0, 2.0, 3.0, 4.0), (2.0, 9.0, 13.0, 6.0, 1.0), 0.7), 0.3),
    (TransferFunction((1.0,), (1.0, 0.2, 4.0)), 1.0),
    (TransferFunction((1.0,), (1.0, 300.0, 2.0)), 10.0),
]
SCIPY_IDS = [f"{type(m).__name__}{i}" for i, (m, _) in enumerate(SCIPY_CASES)]


def _scipy_state_space(model: PlantModel) -> tuple[np.ndarray, ...]:
    """(A, B, C, D) as plant_sim.models made them with scipy.signal.tf2ss."""
    import scipy.signal

    if isinstance(model, Fopdt):
        num, den = (model.k,), (model.tau_s, 1.0)
    elif isinstance(model, Sopdt):
        tau, tau2 = model.time_constants_s
        num, den = (model.k,), (tau * tau2, tau + tau2, 1.0)
    else:
        num, den = model.num, model.den
    if len(den) == 1:
        return (np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[num[-1] / den[0]]]))
    first = next(i for i, x in enumerate(num) if x != 0.0)
    return tuple(np.atleast_2d(m) for m in scipy.signal.tf2ss(np.asarray(num[first:]), np.asarray(den)))


def _scipy_zoh(model: PlantModel, ts_s: float) -> tuple[np.ndarray, ...]:
    """(Ad, B1, B2) as plant_sim.discrete made them: scipy.linalg.expm of the Van Loan matrices."""
    import scipy.linalg

    a, b, _, _ = _scipy_state_space(model)
    n = a.shape[0]

    def vanloan(t: float) -> tuple[np.ndarray, np.ndarray]:
        aug = np.zeros((n + 1, n + 1))
        aug[:n, :n], aug[:n, n:] = a * t, b * t
        e = scipy.linalg.expm(aug)
        return e[:n, :n], e[:n, n:]

    _, eps = split_dead_time(model.theta_s, ts_s)
    ad, _ = vanloan(ts_s)
    phi_late, gamma_late = vanloan((1.0 - eps) * ts_s)
    _, gamma_early = vanloan(eps * ts_s)
    return ad, phi_late @ gamma_early, gamma_late


def _relative_gap(got: np.ndarray, want: np.ndarray) -> float:
    """Largest elementwise difference over the largest magnitude (at least 1)."""
    if want.size == 0:
        return 0.0 if got.shape == want.shape else math.inf
    return float(np.max(np.abs(got - want))) / max(1.0, float(np.max(np.abs(want))))


@pytest.mark.parametrize(("model", "ts_s"), SCIPY_CASES, ids=SCIPY_IDS)
def test_realisation_is_scipy_tf2ss_to_the_bit(model: PlantModel, ts_s: float) -> None:
    """to_state_space() is scipy.signal.tf2ss's controllable canonical form, bit for bit."""
    for got, want in zip(model.to_state_space(), _scipy_state_space(model), strict=True):
        assert got.shape == want.shape
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize(("model", "ts_s"), SCIPY_CASES, ids=SCIPY_IDS)
def test_discretisation_agrees_with_scipy_expm(model: PlantModel, ts_s: float) -> None:
    """Ad, B1 and B2 equal the scipy.linalg.expm path's to 1e-12 of their scale."""
    plant = DiscretePlant(model, ts_s)
    for got, want in zip((plant.ad, plant.b1, plant.b2), _scipy_zoh(model, ts_s), strict=True):
        assert got.shape == want.shape
        assert _relative_gap(got, want) <= 1e-12



# -- steady state ---------------------------------------------------------------------------------------

STEADY_MODELS = [
    Fopdt(k=2.5, tau_s=7.0, theta_s=3.4),
    Sopdt(k=1.5, tau_s=4.0, theta_s=2.0),
    Sopdt(k=-0.8, tau_s=3.0, tau2_s=8.0, theta_s=0.7),
    TransferFunction((2.0, 1.0), (1.0, 1.0)),
    TransferFunction((1.0,), (1.0, 4.0, 6.0, 4.0, 1.0), 1.5),
    TransferFunction((3.0,), (2.0,), 2.5),
]


@pytest.mark.parametrize("model", STEADY_MODELS, ids=lambda m: type(m).__name__)
def test_steady_state_initialisation(model: PlantModel) -> None:
    """Initialised at u0 and held there, y stays at gain*u0 + y_offset."""
    sim = PlantSimulator(model, 0.5, u0=2.5, y_offset=10.0)
    want = model.gain * 2.5 + 10.0
    for _ in range(300):
        assert sim.measure() == pytest.approx(want, rel=0.0, abs=1e-12)
        sim.apply(2.5)
        sim.advance()


def test_step_from_steady_state_is_superposition() -> None:
    """From rest at u0, a step to u1 adds gain-scaled (u1 - u0) times the unit step response."""
    model = Sopdt(k=1.5, tau_s=4.0, tau2_s=6.0, theta_s=2.3)
    plant = DiscretePlant(model, 0.5, y_offset=-3.0)
    plant.initialise(1.0)
    got = _sampled_step(plant, 100, u=3.0)
    unit = _reference(_sopdt_distinct_step(1.5, 4.0, 6.0), 2.3, 0.5, 100)
    want = [-3.0 + 1.5 * 1.0 + 2.0 * v for v in unit]
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-9)


def test_gain_agrees_with_state_space() -> None:
    """The gain property equals D - C A^{-1} B of the realisation, for every model kind."""
    for model in (*STEADY_MODELS[:-1], TransferFunction((0.0, 3.0, 1.0), (2.0, 3.0, 1.0))):
        a, b, c, d = model.to_state_space()
        dc = float((d - c @ np.linalg.solve(a, b))[0, 0])
        assert dc == pytest.approx(model.gain, rel=1e-12)


def test_integrating_plant_has_no_gain_or_nonzero_steady_state() -> None:
    """A pole at the origin: gain and a nonzero steady state are refused, zero is fine."""
    model = TransferFunction((0.5,), (1.0, 0.0))
    assert model.is_integrating
    with pytest.raises(ValueError, match="no DC gain"):
        _ = model.gain
    plant = DiscretePlant(model, 1.0)
    with pytest.raises(ValueError, match=r"u0=1\.0"):
        plant.initialise(1.0)
    plant.initialise(0.0)
    assert plant.output(0.0) == 0.0


# -- noise ------------------------------------------------------------------------------------------------


def _run(sim: PlantSimulator, n: int, u: Callable[[int], float] = lambda i: 1.0) -> list[float]:
    ys = []
    for i in range(n):
        ys.append(sim.measure())
        sim.apply(u(i))
        sim.advance()
    return ys


def _noise_run(sim: PlantSimulator, n: int) -> tuple[list[float], list[float]]:
    """(measurement noise, actuator noise) per sample, read as differences from the noise-free signals."""
    meas, act = [], []
    for _ in range(n):
        meas.append(sim.measure() - sim.true_output())
        act.append(sim.u_effective - sim.u)
        sim.apply(1.0)
        sim.advance()
    return meas, act


PLANT = Sopdt(k=2.0, tau_s=5.0, theta_s=1.5)


def test_noise_reproducible_with_seed() -> None:
    """The same seed gives the same measurements; another seed gives different ones."""
    kwargs = {"measurement_noise_std": 0.2, "actuator_noise_std": 0.1}
    a = _run(PlantSimulator(PLANT, 1.0, seed=7, **kwargs), 600)
    b = _run(PlantSimulator(PLANT, 1.0, seed=7, **kwargs), 600)
    c = _run(PlantSimulator(PLANT, 1.0, seed=8, **kwargs), 600)
    assert a == b
    assert a != c


def test_noise_streams_are_independent() -> None:
    """Enabling one noise leaves the other's sequence unchanged."""
    meas_only, _ = _noise_run(PlantSimulator(PLANT, 1.0, measurement_noise_std=0.2, seed=3), 600)
    _, act_only = _noise_run(PlantSimulator(PLANT, 1.0, actuator_noise_std=0.5, seed=3), 600)
    meas_both, act_both = _noise_run(
        PlantSimulator(PLANT, 1.0, measurement_noise_std=0.2, actuator_noise_std=0.5, seed=3), 600
    )
    assert meas_both == pytest.approx(meas_only, rel=0.0, abs=1e-12)
    assert act_both == act_only
    assert meas_only != pytest.approx(act_only, abs=0.1)


def test_noise_does_not_depend_on_how_often_measure_is_called() -> None:
    """One deviate per sample: reading every sample twice or every other sample sees the same values."""
    often = PlantSimulator(PLANT, 1.0, measurement_noise_std=0.2, seed=5)
    rarely = PlantSimulator(PLANT, 1.0, measurement_noise_std=0.2, seed=5)
    for i in range(400):
        first = often.measure()
        assert often.measure() == first
        if i % 2 == 0:
            assert rarely.measure() == first
        often.advance()
        rarely.advance()


def test_actuator_noise_is_one_sample_per_interval() -> None:
    """A write within the interval gets that interval's actuator noise, not a fresh or no deviate."""
    sim = PlantSimulator(PLANT, 1.0, actuator_noise_std=0.5, seed=9)
    for i in range(50):
        w = sim.u_effective - sim.u
        assert w != 0.0
        sim.apply(float(i))
        assert sim.u_effective == pytest.approx(float(i) + w, abs=1e-12)
        sim.apply(2.0 * i)
        assert sim.u_effective == pytest.approx(2.0 * i + w, abs=1e-12)
        sim.advance()


def test_noise_standard_deviations() -> None:
    """Over many samples the noises have about the requested mean and standard deviation."""
    n = 20_000
    meas, act = _noise_run(
        PlantSimulator(PLANT, 1.0, measurement_noise_std=0.3, actuator_noise_std=0.05, seed=11), n
    )
    for values, std in ((meas, 0.3), (act, 0.05)):
        arr = np.asarray(values)
        assert abs(arr.mean()) < 4.0 * std / math.sqrt(n)
        assert arr.std() == pytest.approx(std, rel=0.03)


def test_no_noise_means_measure_is_true_output() -> None:
    """With both noises off the measurement is exact."""
    sim = PlantSimulator(PLANT, 1.0, u0=1.0, y_offset=4.0)
    for _ in range(50):
        assert sim.measure() == sim.true_output()
        assert sim.u_effective == sim.u
        sim.apply(2.0)
        sim.advance()


# -- disturbances ---------------------------------------------------------------------------------------


def _true_outputs(sim: PlantSimulator, n: int) -> list[float]:
    ys = []
    for _ in range(n):
        ys.append(sim.true_output())
        sim.advance()
    return ys


def test_step_disturbance_lands_on_its_sample() -> None:
    """A step at t = 5 s with Ts = 0.5 s appears from sample 10 on, not before."""
    sim = PlantSimulator(PLANT, 0.5, disturbances=[StepDisturbance(t_s=5.0, magnitude=2.0)])
    ys = _true_outputs(sim, 20)
    assert ys[:10] == [0.0] * 10
    assert ys[10:] == [2.0] * 10


def test_step_disturbance_on_inexact_grid_time() -> None:
    """3 * 0.3 is 0.8999999999999999 in binary; a step at t = 0.9 s must still land on sample 3."""
    sim = PlantSimulator(PLANT, 0.3, disturbances=[StepDisturbance(t_s=0.9, magnitude=1.0)])
    assert _true_outputs(sim, 5) == [0.0, 0.0, 0.0, 1.0, 1.0]


def test_ramp_disturbance_holds_after_end() -> None:
    """A ramp from 2 s to 6 s at 0.5/s rises 0.5 per sample, then holds 2.0."""
    sim = PlantSimulator(PLANT, 1.0, disturbances=[RampDisturbance(t_s=2.0, slope_per_s=0.5, t_end_s=6.0)])
    assert _true_outputs(sim, 10) == [0.0, 0.0, 0.0, 0.5, 1.0, 1.5, 2.0, 2.0, 2.0, 2.0]


def test_disturbances_sum_and_add_to_offset() -> None:
    """Disturbances add to each other and to the plant output at rest."""
    sim = PlantSimulator(
        PLANT,
        1.0,
        u0=1.0,
        y_offset=5.0,
        disturbances=(StepDisturbance(1.0, -1.0), RampDisturbance(2.0, 0.25)),
    )
    ys = _true_outputs(sim, 6)
    base = 5.0 + PLANT.gain
    np.testing.assert_allclose(
        ys, [base, base - 1, base - 1, base - 0.75, base - 0.5, base - 0.25], atol=1e-12
    )


def test_disturbance_validation() -> None:
    """Non-finite values and a ramp ending before it starts are configuration errors."""
    with pytest.raises(ValueError, match="magnitude"):
        StepDisturbance(t_s=1.0, magnitude=math.nan)
    with pytest.raises(ValueError, match="t_end_s"):
        RampDisturbance(t_s=5.0, slope_per_s=1.0, t_end_s=4.0)
    with pytest.raises(ValueError, match="slope_per_s"):
        RampDisturbance(t_s=5.0, slope_per_s=math.inf)


# -- input nonlinearity -----------------------------------------------------------------------------------

VALVE = PiecewiseLinear(((0.0, 0.0), (50.0, 20.0), (100.0, 100.0)))


@pytest.mark.parametrize(
    ("u", "expected"),
    [(0.0, 0.0), (25.0, 10.0), (50.0, 20.0), (75.0, 60.0), (100.0, 100.0), (-10.0, -4.0), (110.0, 116.0)],
)
def test_piecewise_linear_interpolates_and_extrapolates(u: float, expected: float) -> None:
    """Linear between points, end segments extended beyond them."""
    assert VALVE(u) == pytest.approx(expected, rel=1e-14)


@pytest.mark.parametrize(
    ("points", "match"),
    [
        (((0.0, 0.0),), "at least two"),
        (((0.0, 0.0), (0.0, 1.0)), "strictly increasing"),
        (((0.0, 0.0), (2.0, 1.0), (1.0, 3.0)), "strictly increasing"),
        (((0.0, 0.0), (math.nan, 1.0)), "finite"),
    ],
)
def test_piecewise_linear_validation(points: tuple[tuple[float, float], ...], match: str) -> None:
    """Too few, unsorted, repeated or non-finite points are refused."""
    with pytest.raises(ValueError, match=match):
        PiecewiseLinear(points)


def test_nonlinearity_acts_before_the_plant() -> None:
    """Steady state at u0 is gain*f(u0); a step then moves the output by gain*(f(u1) - f(u0))."""
    model = Fopdt(k=0.5, tau_s=2.0, theta_s=1.0)
    sim = PlantSimulator(model, 1.0, u0=25.0, input_nonlinearity=VALVE)
    assert sim.measure() == pytest.approx(0.5 * 10.0)
    ys = _run(sim, 60, lambda i: 75.0)
    assert ys[-1] == pytest.approx(0.5 * 60.0, rel=1e-9)
    assert sim.u == 75.0
    assert sim.u_effective == pytest.approx(60.0)


# -- state ------------------------------------------------------------------------------------------------


def _full_sim() -> PlantSimulator:
    return PlantSimulator(
        Sopdt(k=1.2, tau_s=6.0, tau2_s=2.0, theta_s=3.7),
        0.5,
        u0=40.0,
        y_offset=3.0,
        measurement_noise_std=0.1,
        actuator_noise_std=0.5,
        disturbances=(StepDisturbance(30.0, 1.0), RampDisturbance(60.0, -0.02, 120.0)),
        input_nonlinearity=VALVE,
        seed=42,
    )


def _closed_loop(sim: PlantSimulator, n: int) -> list[tuple[float, float, float]]:
    """A crude integral controller, so the input depends on every earlier measurement."""
    trace = []
    for _ in range(n):
        y = sim.measure()
        trace.append((y, sim.true_output(), sim.u_effective))
        sim.apply(sim.u + 0.3 * (20.0 - y))
        sim.advance()
    return trace


def test_snapshot_restore_split_run_equals_one_run() -> None:
    """Run 500 samples; or run 120, snapshot, wander off, restore and run 380: bitwise equal."""
    whole = _closed_loop(_full_sim(), 500)

    sim = _full_sim()
    first = _closed_loop(sim, 120)
    snap = sim.snapshot()
    sim.apply(-1000.0)
    _closed_loop(sim, 333)
    sim.restore(snap)
    assert sim.k == 120
    second = _closed_loop(sim, 380)
    assert first + second == whole

    fresh = _full_sim()
    fresh.restore(snap)
    assert _closed_loop(fresh, 380) == second


def test_discrete_plant_snapshot_restore() -> None:
    """The plant's own state value continues a run exactly, in another plant object too."""
    model = TransferFunction((1.0, 2.0), (1.0, 4.0, 6.0, 4.0, 1.0), 2.6)
    inputs = [math.sin(0.1 * i) for i in range(200)]
    one = DiscretePlant(model, 0.4)
    whole = []
    for u in inputs:
        whole.append(one.output(u))
        one.advance(u)
    a = DiscretePlant(model, 0.4)
    b = DiscretePlant(model, 0.4)
    split = []
    for u in inputs[:77]:
        split.append(a.output(u))
        a.advance(u)
    b.restore(a.snapshot())
    for u in inputs[77:]:
        split.append(b.output(u))
        b.advance(u)
    assert split == whole


def test_restore_refuses_a_foreign_snapshot() -> None:
    """A snapshot from a differently configured simulator is a bug, reported as ValueError."""
    snap = _full_sim().snapshot()
    with pytest.raises(ValueError, match="noise"):
        PlantSimulator(Sopdt(k=1.2, tau_s=6.0, tau2_s=2.0, theta_s=3.7), 0.5).restore(snap)
    other = PlantSimulator(Fopdt(k=1.0, tau_s=6.0), 0.5, measurement_noise_std=0.1, actuator_noise_std=0.5)
    with pytest.raises(ValueError, match="does not fit"):
        other.restore(snap)


def test_non_finite_input_is_ignored_and_counted() -> None:
    """NaN and inf writes leave the previous input held and are counted; the trajectory is unchanged."""
    clean = PlantSimulator(PLANT, 1.0)
    dirty = PlantSimulator(PLANT, 1.0)
    want = _run(clean, 30, lambda i: 1.0)
    got = []
    for i in range(30):
        got.append(dirty.measure())
        dirty.apply(1.0 if i == 0 else (math.nan, math.inf, -math.inf, 1.0)[i % 4])
        dirty.advance()
    assert got == want
    assert dirty.u == 1.0
    assert dirty.rejected_input_count == 22


# -- validation -------------------------------------------------------------------------------------------


BAD_PARAMETERS: list[tuple[Callable[[], object], str]] = [
    (lambda: Fopdt(k=0.0, tau_s=1.0), r"k must be .* got 0\.0"),
    (lambda: Fopdt(k=math.nan, tau_s=1.0), r"k must be .* got nan"),
    (lambda: Fopdt(k=1.0, tau_s=0.0), r"tau_s .* got 0\.0"),
    (lambda: Fopdt(k=1.0, tau_s=-2.0), r"tau_s .* got -2\.0"),
    (lambda: Fopdt(k=1.0, tau_s=math.inf), r"tau_s .* got inf"),
    (lambda: Fopdt(k=1.0, tau_s=1.0, theta_s=-0.5), r"theta_s .* got -0\.5"),
    (lambda: Fopdt(k=1.0, tau_s=1.0, theta_s=math.nan), r"theta_s .* got nan"),
    (lambda: Sopdt(k=1.0, tau_s=1.0, tau2_s=0.0), r"tau2_s .* got 0\.0"),
    (lambda: Sopdt(k=1.0, tau_s=-1.0), r"tau_s .* got -1\.0"),
    (lambda: TransferFunction((1.0,), (0.0, 1.0)), r"den leading coefficient .* den=\(0\.0, 1\.0\)"),
    (lambda: TransferFunction((1.0, 0.0, 0.0), (1.0, 1.0)), "must be proper"),
    (lambda: TransferFunction((), (1.0, 1.0)), "num must have at least one"),
    (lambda: TransferFunction((1.0,), ()), "den must have at least one"),
    (lambda: TransferFunction((0.0, 0.0), (1.0, 1.0)), "num must have a nonzero"),
    (lambda: TransferFunction((1.0,), (1.0, math.inf)), r"den coefficients must be finite"),
    (lambda: TransferFunction((1.0,), (1.0, 1.0), -1.0), r"theta_s .* got -1\.0"),
    (lambda: DiscretePlant(Fopdt(1.0, 1.0), 0.0), r"ts_s .* got 0\.0"),
    (lambda: DiscretePlant(Fopdt(1.0, 1.0), math.nan), r"ts_s .* got nan"),
    (lambda: PlantSimulator(Fopdt(1.0, 1.0), 1.0, u0=math.inf), r"u0 .* got inf"),
    (lambda: PlantSimulator(Fopdt(1.0, 1.0), 1.0, measurement_noise_std=-0.1), "measurement_noise_std"),
    (lambda: PlantSimulator(Fopdt(1.0, 1.0), 1.0, actuator_noise_std=math.nan), "actuator_noise_std"),
]


@pytest.mark.parametrize(("build", "match"), BAD_PARAMETERS, ids=[m for _, m in BAD_PARAMETERS])
def test_bad_parameters_raise_value_error(build: Callable[[], object], match: str) -> None:
    """Bad parameters are refused at construction with the field and the value in the message."""
    with pytest.raises(ValueError, match=match):
        build()


def test_models_are_frozen_and_coerced() -> None:
    """Models are immutable values; TF coefficients become tuples of floats."""
    tf = TransferFunction((1, 2), (1, 3, 2))
    assert tf.num == (1.0, 2.0)
    assert isinstance(tf.den[0], float)
    assert tf == TransferFunction((1.0, 2.0), (1.0, 3.0, 2.0))
    with pytest.raises(AttributeError):
        tf.theta_s = 1.0  # type: ignore[misc]
    assert Sopdt(k=1.0, tau_s=3.0).time_constants_s == (3.0, 3.0)


def test_public_api() -> None:
    """The package exports exactly the documented names."""
    assert set(plant_sim.__all__) == {
        "DiscretePlant",
        "Disturbance",
        "Fopdt",
        "NoiseState",
        "PiecewiseLinear",
        "PlantModel",
        "PlantSimulator",
        "PlantState",
        "RampDisturbance",
        "SimulatorSnapshot",
        "Sopdt",
        "StateSpace",
        "StepDisturbance",
        "TransferFunction",
        "split_dead_time",
    }
    for name in plant_sim.__all__:
        assert hasattr(plant_sim, name)
