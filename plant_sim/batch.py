r"""Many :class:`~plant_sim.simulator.PlantSimulator` cases stepped in lockstep on numpy arrays.

The robustness map runs one plant configuration over B true plants and seeds beside a batched
controller. :class:`BatchSimulator` takes the B simulators as built (any orders, dead times, noises,
disturbances and input nonlinearities, each at its own sample) and carries each case on as its own
simulator would::

    y = batch.measure(); batch.apply(u); batch.advance()       # y and u are (B,) arrays

For a case whose plant has at most three states, ``y[i]`` is the float ``sims[i].measure()`` would
return after ``sims[i].apply(u[i])`` and ``sims[i].advance()`` on the same inputs, to the bit: every
value goes through the same IEEE operations in the same order as in the scalar code, on arrays of
per-case coefficients instead of scalars.

How each part keeps the floats
------------------------------
- **Plant.** For n <= 3 states :class:`~plant_sim.discrete.DiscretePlant` sums
  :math:`x_i' = a_{i0} x_0 + \dots + p_i v_1 + q_i v_2` and :math:`y = y_\text{offset} + c_0 x_0 + \dots
  + D v` left to right. Here every case is padded to the batch's largest order N and the same terms are
  summed left to right. The padding is exact, signed zeros included: a padded state stays +0.0 (its
  row's coefficients are +0.0, and its own term 0.0 · 0.0 is +0.0), a padded coefficient in a real row
  is -0.0, so a padded term is -0.0, and s + (-0.0) is s for every s. For n > 3 the scalar plant uses
  a matrix product and :func:`math.fsum`; the left-to-right sums here agree with those to rounding only.
- **Dead time.** Each case reads its own lags from one ring of past effective inputs, written at rows
  r and r + L, so that any lag up to L is one flat gather without a modulo.
- **Noise.** Each case's two streams are copies of its simulator's, drawn ahead a chunk of samples at
  a time by :meth:`~plant_sim.effects.NoiseStream.draw_many`: the deviates of one ``draw()`` a sample.
- **Disturbances.** ``values_at`` does the scalar ``value_at``'s operations on a chunk of sample times,
  once per group of cases with the same disturbances, summed in the scalar's order.
- **Input nonlinearity.** Each case's :class:`~plant_sim.effects.PiecewiseLinear` segments, padded with
  +inf breakpoints; a case without one has the one segment (0, -0.0, 1): -0.0 + 1 · (u - 0) is u.

Speed
-----
Every choice (orders, lags, nonlinearities, cases without dead time) is made at construction; a sample
is about 25 numpy calls on arrays of B to (N + 2)·N·B elements. On the two-vCPU development VM, for
B = 1000 SOPDT cases with a step disturbance, ``measure`` + ``apply`` + ``advance`` took 20–25 µs a
sample (≈ 10 µs more with a nonlinearity) when the machine was quiet, against ≈ 1.7 ms for the 1000
simulators one by one; the noise, drawn ahead, adds 10–20 ns a deviate (two a case-sample), most of
it the generator's own. At B = 1 numpy's per-call overhead makes a sample ≈ 12 µs, against ≈ 1.7 µs
for one simulator: a batch pays from about ten cases on.

Not covered: :meth:`~plant_sim.simulator.PlantSimulator.add_output_step` and
:meth:`~plant_sim.simulator.PlantSimulator.set_noise_std` during the run (build the simulators as they
should start instead), and a plant diverging until a state overflows: 0 · inf is nan, so a padded
term is no longer -0.0 there.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from plant_sim.discrete import DiscretePlant, PlantState
from plant_sim.effects import Disturbance, NoiseState, NoiseStream, PiecewiseLinear
from plant_sim.simulator import PlantSimulator, SimulatorSnapshot

_TABLE_VALUES = 1 << 20
"""Values per table of the per-sample schedule (chunk samples × cases): 8 MiB each, three tables.
From 256 to 2097 samples a chunk, a 1500-sample run of 1000 noisy cases cost the same within 10 %."""
_CHUNK_MIN, _CHUNK_MAX = 256, 4096
"""Bounds on the chunk: one generator call costs as much as ~400 deviates, so fewer than a few hundred
deviates a call would double the cost of the noise."""


def _stream_copy(state: NoiseState) -> NoiseStream:
    """A private stream in ``state``; PlantSimulator's generators come from default_rng, hence PCG64."""
    stream = NoiseStream(np.random.Generator(np.random.PCG64(0)), state.std)
    stream.restore(state)
    return stream


def _later_steps(snap: SimulatorSnapshot) -> tuple[float, float]:
    """The output steps acting, and pending, from the sample after ``snap`` on, as advance() leaves them."""
    if snap.output_steps_pending:
        return snap.output_steps + snap.output_steps_pending, 0.0
    return snap.output_steps, snap.output_steps_pending


def _replayed(state: NoiseState | None, draws: int) -> NoiseState | None:
    """The state of a stream that was in ``state`` after ``draws`` more draws."""
    if state is None:
        return None
    stream = _stream_copy(state)
    stream.draw_many(draws)
    return stream.snapshot()


def _plant_coefficients(plants: Sequence[DiscretePlant], n: int) -> tuple[np.ndarray, np.ndarray]:
    """The plants' coefficients padded to ``n`` states as the module docstring says.

    Returns ``(adv, out)``: ``adv[j, i, b]`` weighs term j of state row i of case b, the terms being
    :math:`x_0 \\dots x_{n-1}, v_1, v_2`; ``out[j, b]`` weighs row j of the state array
    (:math:`x_0 \\dots x_{n-1}, v_1, v_2, v`) in the output, 0 for the unused rows of v_1, v_2.
    """
    adv = np.zeros((n + 2, n, len(plants)))
    out = np.zeros((n + 3, len(plants)))
    for b, p in enumerate(plants):
        m = p.order
        adv[:n, :m, b] = -0.0
        adv[:m, :m, b] = p.ad.T
        adv[n, :m, b] = p.b1[:, 0]
        adv[n + 1, :m, b] = p.b2[:, 0]
        out[:n, b] = -0.0
        out[:m, b] = p.c[0]
        out[n + 2, b] = p.d[0, 0]
    return adv, out


class _Shapes:
    """Every case's input nonlinearity at once, in place on a (B,) array; the identity where it has none.

    The segment of ``u`` is the number of interior breakpoints <= ``u`` (``bisect_right``), counted
    against breakpoints padded with +inf, which a finite ``u`` never reaches.
    """

    __slots__ = ("_base", "_breaks", "_found", "_index", "_passed", "_segments", "_step")

    def __init__(self, shapes: Sequence[PiecewiseLinear | None]) -> None:
        size = len(shapes)
        inner = max(len(f.breakpoints) for f in shapes if f is not None)
        self._breaks = np.full((inner, size), np.inf)
        segments = np.empty((3, size, inner + 1))
        segments[:] = np.array((0.0, -0.0, 1.0))[:, None, None]
        for b, f in enumerate(shapes):
            if f is not None:
                self._breaks[: len(f.breakpoints), b] = f.breakpoints
                segments[:, b, : len(f.segments)] = np.array(f.segments).T
        self._segments = segments.reshape(3, -1)
        self._base = np.arange(size) * (inner + 1)
        self._index = np.empty(size, dtype=np.intp)
        self._passed = np.empty(size, dtype=bool)
        self._found = np.empty((3, size))
        self._step = np.empty(size)

    def __call__(self, u: np.ndarray) -> None:
        """``u[b] = f_b(u[b])``, to the bit of :meth:`PiecewiseLinear.__call__`."""
        index = self._index
        np.copyto(index, self._base)
        for row in self._breaks:
            np.add(index, np.greater_equal(u, row, out=self._passed), out=index)
        u0, f0, slope = np.take(self._segments, index, axis=1, out=self._found, mode="clip")
        np.multiply(slope, np.subtract(u, u0, out=self._step), out=self._step)
        np.add(f0, self._step, out=u)


class _Schedule:
    """What depends only on the sample: each case's noise deviates and disturbance sum, a chunk ahead.

    ``meas[t]``, ``act[t]`` and ``dist[t]`` are the (B,) values of sample ``start + t`` (counted from
    the batch's first sample). Cases with the same sample index, output steps and disturbances share
    one evaluation of the disturbances.
    """

    __slots__ = ("_groups", "_members", "_streams", "_ts_s", "act", "dist", "length", "meas")

    def __init__(
        self, sims: Sequence[PlantSimulator], snaps: Sequence[SimulatorSnapshot], length: int
    ) -> None:
        size = len(sims)
        self.length = length
        self._ts_s = sims[0].ts_s
        self.meas = np.zeros((self.length, size))
        self.act = np.zeros((self.length, size))
        self.dist = np.empty((self.length, size))
        self._streams: list[tuple[np.ndarray, int, NoiseStream, float]] = []
        for b, s in enumerate(snaps):
            if s.measurement_noise is not None:
                self._streams.append(
                    (self.meas, b, _stream_copy(s.measurement_noise), s.measurement_noise_now)
                )
            if s.actuator_noise is not None:
                self._streams.append((self.act, b, _stream_copy(s.actuator_noise), s.actuator_noise_now))
        keys: dict[str, int] = {}
        self._groups: list[tuple[int, float, float, tuple[Disturbance, ...]]] = []
        members = []
        for sim, s in zip(sims, snaps, strict=True):
            group = (s.k, s.output_steps, _later_steps(s)[0], sim.disturbances)
            # repr, not ==: it tells a step of -0.0 from one of 0.0.
            members.append(keys.setdefault(repr(group), len(keys)))
            if len(keys) > len(self._groups):
                self._groups.append(group)
        self._members = np.array(members, dtype=np.intp)
        self.fill(0)

    def fill(self, start: int) -> None:
        """The rows of samples ``start`` to ``start + length - 1`` of the batch."""
        n = self.length
        for table, b, stream, now in self._streams:
            if start == 0:
                # The simulator drew its first sample's deviate when it began that sample.
                table[0, b] = now
                table[1:, b] = stream.draw_many(n - 1)
            else:
                table[:, b] = stream.draw_many(n)
        sums = np.empty((n, len(self._groups)))
        for g, (k0, first_steps, steps, disturbances) in enumerate(self._groups):
            total = sums[:, g]
            total[:] = steps
            if start == 0:
                total[0] = first_steps
            times_s = np.arange(k0 + start, k0 + start + n).astype(float) * self._ts_s
            for d in disturbances:
                total += d.values_at(times_s)
        np.take(sums, self._members, axis=1, out=self.dist, mode="clip")


class BatchSimulator:
    r"""B plant simulators stepped together, each case exactly as its own simulator would go on.

    Per sample, as with one simulator: ``y = measure()``, ``apply(u)``, ``advance()``, on (B,) arrays.
    The simulators are read once (their snapshots) and never stepped or changed;
    ``sims[i].restore(batch.snapshot(i))`` carries case i on alone. The module docstring says what is
    equal to the bit.

    Parameters
    ----------
    sims : the cases, at least one, all with the same ``ts_s``.
    chunk_samples : samples of noise and disturbances drawn ahead at a time; by default about 2**20
        values per table (1048 samples for 1000 cases), within 256 to 4096 samples.

    Raises
    ------
    ValueError
        If ``sims`` is empty, their sample times differ or ``chunk_samples`` < 1.
    """

    __slots__ = (
        "_adv",
        "_adv_pair",
        "_adv_rest",
        "_delays",
        "_j",
        "_lag0",
        "_length",
        "_n",
        "_ok",
        "_orders",
        "_out",
        "_out_first",
        "_out_rest",
        "_phase",
        "_prod_adv",
        "_prod_out",
        "_rejected",
        "_ring",
        "_ring_flat",
        "_row",
        "_schedule",
        "_shape",
        "_snaps",
        "_state",
        "_tap_base",
        "_tap_index",
        "_taps",
        "_terms",
        "_ts_s",
        "_u",
        "_ueff",
        "_x",
        "_y_offset",
    )

    def __init__(self, sims: Sequence[PlantSimulator], *, chunk_samples: int | None = None) -> None:
        if not sims:
            raise ValueError("a batch needs at least one simulator, got none")
        if chunk_samples is None:
            chunk_samples = min(_CHUNK_MAX, max(_CHUNK_MIN, _TABLE_VALUES // len(sims)))
        elif chunk_samples < 1:
            raise ValueError(f"chunk_samples must be >= 1, got {chunk_samples!r}")
        self._ts_s = sims[0].ts_s
        for i, sim in enumerate(sims):
            if sim.ts_s != self._ts_s:
                raise ValueError(f"simulator {i} samples at ts_s={sim.ts_s!r}, simulator 0 at {self._ts_s!r}")
        self._snaps = tuple(sim.snapshot() for sim in sims)
        plants = [sim.plant for sim in sims]
        self._orders = tuple(p.order for p in plants)
        self._delays = tuple(p.delay_samples for p in plants)
        self._j = 0
        self._u = np.array([s.u for s in self._snaps], dtype=float)
        self._ok = np.empty(len(sims), dtype=bool)
        self._rejected = np.array([s.rejected_input_count for s in self._snaps], dtype=np.int64)
        self._ueff = np.empty(len(sims))
        self._build_plant(plants)
        self._build_delay_line(plants)
        shapes = [sim.input_nonlinearity for sim in sims]
        self._shape = None if all(f is None for f in shapes) else _Shapes(shapes)
        self._schedule = _Schedule(sims, self._snaps, chunk_samples)
        self._row = 0

    def _build_plant(self, plants: Sequence[DiscretePlant]) -> None:
        n = self._n = max(self._orders)
        self._adv, self._out = _plant_coefficients(plants, n)
        self._y_offset = np.array([p.y_offset for p in plants])
        # Rows: the states x_0..x_{n-1}; v_1 = u(k-d-1) and v_2 = u(k-d) of the advance; the v(kT_s) of
        # the output. The products go to fixed buffers, summed through views made here once.
        self._state = np.zeros((n + 3, len(plants)))
        for b, s in enumerate(self._snaps):
            self._state[: len(s.plant.x), b] = s.plant.x
        self._x = self._state[:n]
        self._taps = self._state[n:]
        self._terms = self._state[: n + 2, None, :]
        self._prod_adv = np.empty_like(self._adv)
        self._adv_pair = (self._prod_adv[0], self._prod_adv[1])
        self._adv_rest = tuple(self._prod_adv[2:])
        self._prod_out = np.empty_like(self._out)
        rows = [self._prod_out[j] for j in (*range(n), n + 2)]
        self._out_first = rows[0]
        self._out_rest = tuple(rows[1:])

    def _build_delay_line(self, plants: Sequence[DiscretePlant]) -> None:
        size = len(plants)
        delays = np.array(self._delays)
        lag_v = delays + np.array([p.delay_fraction > 0.0 for p in plants])
        length = int(delays.max()) + 2
        self._length = length
        self._phase = 0
        self._ring = np.zeros((2 * length, size))
        self._ring_flat = self._ring.reshape(-1)
        for b, s in enumerate(self._snaps):
            for lag, value in enumerate(reversed(s.plant.u_history), start=1):
                self._ring[-lag % length, b] = self._ring[-lag % length + length, b] = value
        # The advance's taps: v_1, v_2 and the next sample's v, as lags from the sample advanced. Lag 0
        # of v is the input being applied, which measure() writes in; its tap only holds the place.
        lags = np.stack((delays + 1, delays, np.maximum(lag_v - 1, 0)))
        self._tap_base = np.arange(size) - lags * size
        self._tap_index = np.empty_like(self._tap_base)
        self._state[-1] = self._ring[length - lag_v, np.arange(size)]
        lag0 = lag_v == 0
        self._lag0 = lag0 if lag0.any() else None

    # -- description -------------------------------------------------------------------------------

    @property
    def size(self) -> int:
        """Number of cases B."""
        return len(self._snaps)

    @property
    def ts_s(self) -> float:
        """Sample time in seconds, shared by every case."""
        return self._ts_s

    @property
    def k(self) -> np.ndarray:
        """Each case's sample index, (B,) ints."""
        return np.array([s.k for s in self._snaps], dtype=np.int64) + self._j

    @property
    def rejected_input_count(self) -> np.ndarray:
        """Each case's count of ignored non-finite inputs, its simulator's before the batch included."""
        return self._rejected.copy()

    # -- per sample ---------------------------------------------------------------------------------

    def measure(self) -> np.ndarray:
        """Each case's measured output :math:`y_m(k)`, as a new (B,) array."""
        if self._lag0 is not None:
            np.copyto(self._taps[2], self._effective_input(), where=self._lag0)
        np.multiply(self._out, self._state, out=self._prod_out)
        y: np.ndarray = np.add(self._y_offset, self._out_first)
        for term in self._out_rest:
            np.add(y, term, out=y)
        np.add(y, self._schedule.dist[self._row], out=y)
        np.add(y, self._schedule.meas[self._row], out=y)
        return y

    def apply(self, u: np.ndarray) -> None:
        """Hold ``u[i]`` in case i over the coming interval; a non-finite ``u[i]`` is ignored and counted.

        Raises
        ------
        ValueError
            If ``u`` is not of shape (B,).
        """
        u = np.asarray(u, dtype=float)
        if u.shape != self._u.shape:
            raise ValueError(f"expected u of shape {self._u.shape}, got {u.shape}")
        ok = np.isfinite(u, out=self._ok)
        np.copyto(self._u, u, where=ok)
        if not ok.all():
            self._rejected += ~ok

    def advance(self) -> None:
        """Integrate one sample interval in every case and move to the next sample."""
        ueff = self._effective_input()
        r, length = self._phase, self._length
        self._ring[r] = ueff
        self._ring[r + length] = ueff
        np.add(self._tap_base, (r + length) * ueff.shape[0], out=self._tap_index)
        # The indices are in range by construction; "clip" spares the buffered check of "raise".
        np.take(self._ring_flat, self._tap_index, out=self._taps, mode="clip")
        if self._n:
            np.multiply(self._adv, self._terms, out=self._prod_adv)
            x = self._x
            np.add(*self._adv_pair, out=x)
            for term in self._adv_rest:
                np.add(x, term, out=x)
        self._j += 1
        self._phase = r + 1 if r + 1 < length else 0
        self._row += 1
        if self._row == self._schedule.length:
            self._schedule.fill(self._j)
            self._row = 0

    def _effective_input(self) -> np.ndarray:
        u = self._ueff
        np.add(self._u, self._schedule.act[self._row], out=u)
        if self._shape is not None:
            self._shape(u)
        return u

    # -- state -------------------------------------------------------------------------------------

    def snapshot(self, i: int) -> SimulatorSnapshot:
        """Case ``i``'s state, equal to its simulator's snapshot after the same samples and inputs.

        It replays the case's noise streams from the start of the batch: cheap once, not per sample.
        """
        first = self._snaps[i]
        n, d = self._orders[i], self._delays[i]
        top = self._phase + self._length
        steps, pending = _later_steps(first) if self._j else (first.output_steps, first.output_steps_pending)
        return SimulatorSnapshot(
            k=first.k + self._j,
            u=float(self._u[i]),
            rejected_input_count=int(self._rejected[i]),
            plant=PlantState(
                x=tuple(self._state[:n, i].tolist()),
                u_history=tuple(self._ring[top - d - 2 : top, i].tolist()),
            ),
            measurement_noise=_replayed(first.measurement_noise, self._j),
            actuator_noise=_replayed(first.actuator_noise, self._j),
            measurement_noise_now=float(self._schedule.meas[self._row, i]),
            actuator_noise_now=float(self._schedule.act[self._row, i]),
            output_steps=steps,
            output_steps_pending=pending,
        )
