"""The fixed-step run loop: three phases on one time line.

1. a vehicle whose magnets and sensors are all on rigid ground runs alone, by the exact
   RK4 map of its LTI model in modal coordinates (:class:`~.kernel.GroundSolver`), or,
   for a nonlinear magnet or a loop delay, by the compiled vehicle-only RK4 step
   (:class:`~.kernel.CompiledGround`);
2. while any vehicle may be on a span, the vehicles there and the girder modes of the
   segment's window (:mod:`.window`) run together through the compiled RK4 steps of the
   coupled model of that window (chunks of :data:`CHUNK` steps, support crossings made
   step boundaries); the modes outside the window take the same RK4 steps unloaded
   (:class:`~.window.FreeRK4`), so the result is that of every mode in the kernel;
3. between and after, the girder modes vibrate freely in closed form
   (:meth:`~maglev_ctrl.guideway.modal.ModalModel.free_steps`, exact).

With a loop delay (:class:`~.kernel.DelayLine`) every vehicle state carries its delay
buffer (``coupled.nx_ext`` values) through all phases, and every compiled call gets the
delay line's per-step weights.

Interrupts: while the loop runs in the main thread, SIGINT only sets a flag that is
checked between compiled calls, so CasADi is never interrupted inside a call; the loop
then stops and the result keeps every finished step (``complete=False``).  A
``KeyboardInterrupt`` raised by a progress callback stops the loop the same way.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Callable, Iterator

import numpy as np

from .assemble import Recorder
from .standstill import parked_vehicle_offsets

__all__ = ["FixedStepLoop", "CHUNK", "GROUND_CHUNK", "sigint_deferred"]

CHUNK = 128  # steps per compiled call; a coupled segment's last call is padded with h = 0 steps
INPUT_BLOCK = 16  # chunks whose inputs are evaluated in one call (each evaluation has a fixed cost)
GROUND_CHUNK = 2048
FAR = -1e7  # an empty vehicle slot sits here, far from every span and at rest


class _Stop(Exception):
    """Raised between compiled calls once an interrupt was asked for."""


@contextmanager
def sigint_deferred() -> Iterator[list[bool]]:
    """Within the block, SIGINT sets ``flag[0]`` instead of raising (main thread only;
    elsewhere the flag stays False and signals behave as before)."""
    flag = [False]
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signum, frame):  # noqa: ARG001
        flag[0] = True

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)


class FixedStepLoop:
    """One fixed-step run over a plan's time line (see the module text)."""

    def __init__(self, plan, inputs, recorder: Recorder, kernels: dict, ground,
                 progress: Callable[[int], None], delay=None):
        """``kernels``: for the first unit of every segment's girder window, the
        :class:`~.window.GirderWindow`, its coupled model and its compiled chunk."""
        self.plan, self.inputs, self.rec = plan, inputs, recorder
        self.kernels, self.ground = kernels, ground
        self.progress = progress
        self.delay = delay  # the DelayLine, None without a loop delay
        Nv, nm = plan.sc.n_vehicles, plan.n_modes
        # the static state x = 0 (its controller voltage, the delay history, is 0)
        self.nxe = plan.model.n_states + (plan.model.n_loops * delay.capacity if delay else 0)
        self.xv = [np.zeros(self.nxe) for _ in range(Nv)]
        self.done_v = [0] * Nv  # steps integrated per vehicle
        self.q, self.qd = np.zeros(nm), np.zeros(nm)
        self.n_girder = 0  # steps of the girder time line done
        self.flag = [False]
        self._ubuf: dict = {}  # the chunks' input arrays (_input_buffers)
        self._rows: dict = {}  # the chunks' rows read (_read_rows)

    def start_parked(self, mode_index: int | None, mode_velocity: float) -> None:
        """A parked run (speed 0) starts from the static state of the vehicles on the
        sagging girder, plus ``mode_velocity`` on the girder mode ``mode_index`` and the
        scenario's initial gap offset (``initial_gap_loop``)."""
        plan = self.plan
        if plan.timeline.segments:  # one segment: the parked vehicles on their window
            seg = plan.timeline.segments[0]
            win, cm, _ = self.kernels[seg.first_unit]
            nx, K = self.nxe, cm.n_vehicles
            X = cm.static_state(self._parameters(cm, win, seg, 0.0))
            for s, i in enumerate(seg.active):
                self.xv[i] = X[s * nx:(s + 1) * nx]
            self.q[win.index], self.qd[win.index] = win.pair_from_window(X[nx * K:])
        if mode_index is not None:
            self.qd[mode_index] += mode_velocity
        for i, dx in parked_vehicle_offsets(plan.sc, plan.model).items():  # scenario.initial_gap_loop
            self.xv[i] = self.xv[i].copy()
            self.xv[i][:dx.size] += dx  # the model states; a delay buffer keeps the static history

    @property
    def n_done(self) -> int:
        """Steps finished by every part of the system."""
        return min(self.done_v + [self.n_girder])

    def _check(self) -> None:
        if self.flag[0]:
            raise _Stop

    def run(self, flag: list[bool] | None = None) -> bool:
        """Integrate the whole time line; False when interrupted (the finished part is
        kept).  ``flag[0]`` True (set by :func:`sigint_deferred`) stops the loop between
        compiled calls."""
        N = self.plan.n_steps
        self.flag = flag if flag is not None else [False]
        try:
            for seg in self.plan.timeline.segments:
                # every vehicle is on the ground until the segment starts (segments are cut
                # at every window edge), so all advance together
                for i in range(self.plan.sc.n_vehicles):
                    self.ground_run(i, seg.n0)
                self.girder_free(seg.n0)
                self.coupled_segment(seg)
            for i in range(self.plan.sc.n_vehicles):
                self.ground_run(i, N)
            self.girder_free(N)
        except (_Stop, KeyboardInterrupt):
            # the girder is free up to where every vehicle is (no segment starts before)
            self.progress = lambda k: None
            self.girder_free(min(self.done_v))
            return False
        return True

    def ground_run(self, i: int, n1: int) -> None:
        """Vehicle i alone on the ground from its current step to n1.  Exactly at rest with
        zero inputs (a smooth track before the vehicle's first span) under a linear map, it
        stays so: the steps are recorded as rest at once."""
        h = self.plan.sc.dt_s
        if self.done_v[i] < n1 and self.inputs.is_zero and self.ground.rest_is_exact and not self.xv[i].any():
            self._check()
            n0 = self.done_v[i]
            self.rec.vehicle_at_rest(i, n0, n1 - n0)
            self.done_v[i] = n1  # first: a progress callback may raise KeyboardInterrupt
            self.progress(n1 - n0)
            return
        while self.done_v[i] < n1:
            self._check()
            n0 = self.done_v[i]
            k = min(GROUND_CHUNK, n1 - n0)
            U = self.inputs(n0 * h + 0.5 * h * np.arange(2 * k + 1), [i], self.ground.input_rows)
            self.xv[i], Y = self.ground.run_half_steps(self.xv[i], U, n0 * h)
            self.rec.store_vehicle(i, n0, Y, owned=True)
            self.done_v[i] = n0 + k
            self.progress(k)

    def girder_free(self, n1: int) -> None:
        """The girder modes in free vibration from the girder's current step to n1."""
        if n1 <= self.n_girder:
            return
        h, modes, n = self.plan.sc.dt_s, self.plan.modes, n1 - self.n_girder
        if self.plan.n_modes and not (self.q.any() or self.qd.any()):
            self.rec.girder_at_rest(self.n_girder, n)  # exactly at rest: stays so
        elif self.plan.n_modes:
            Q, _, QDD = modes.free_steps(self.q, self.qd, h, n)
            self.rec.store_girder(self.n_girder, Q, QDD, owned=True)
            self.q, self.qd, _ = modes.free_vibration(self.q, self.qd, n * h)
        done, self.n_girder = n1 - self.n_girder, n1  # first: a progress callback may raise KeyboardInterrupt
        self.progress(done)

    @staticmethod
    def _chunk_times(ts, hs, j, k):
        """Step times and lengths of one compiled chunk (k steps from step j, padded with
        h = 0 steps) and the times of its inputs (start, middle and end of every step)."""
        tt = np.zeros(CHUNK)
        hh = np.zeros((1, CHUNK))  # padded steps have h = 0
        tt[:k], hh[0, :k] = ts[j:j + k], hs[j:j + k]
        tt[k:] = ts[j + k - 1] + hs[j + k - 1]
        t_in = np.empty(2 * CHUNK + 1)
        t_in[0:-1:2], t_in[1::2], t_in[-1] = tt, tt + 0.5 * hh[0], tt[-1] + hh[0, -1]
        t_in[2:-1:2] = tt[1:]
        return tt, hh, t_in

    def _chunk_inputs(self, ts, hs, j, act, K):
        """The next chunks from step j (up to :data:`INPUT_BLOCK`), one after the other:
        ``(j, k, tt, hh, U0, Uh, U1)`` with the (slot-padded) inputs at its step starts,
        middles and ends, in arrays reused by the next chunk (use them before taking it);
        the inputs of all of them come from one evaluation."""
        specs = []
        while j < len(ts) and len(specs) < INPUT_BLOCK:
            k = min(CHUNK, len(ts) - j)
            specs.append((j, k, *self._chunk_times(ts, hs, j, k)))
            j += k
        Ua = self.inputs(np.concatenate([sp[4] for sp in specs]), act)
        n_in, m = 2 * CHUNK + 1, Ua.shape[0]
        Us = self._input_buffers(self.plan.model.n_inputs * K, m)
        for b, (jj, k, tt, hh, _) in enumerate(specs):
            Ub = Ua[:, b * n_in:(b + 1) * n_in]
            for Ux, cols in zip(Us, (Ub[:, 0:-1:2], Ub[:, 1::2], Ub[:, 2::2])):
                Ux[:m] = cols
            yield jj, k, tt, hh, *Us

    def _input_buffers(self, rows: int, m: int) -> list:
        """The three input arrays ``U0, Uh, U1`` (rows x CHUNK, column-major, as the compiled
        chunk reads them in place) of a chunk, reused from chunk to chunk: the rows past
        the first ``m`` (the empty slots') are zeros."""
        if rows not in self._ubuf:
            self._ubuf[rows] = ([np.zeros((rows, CHUNK), order="F") for _ in range(3)], 0)
        Us, filled = self._ubuf[rows]
        for Ux in Us:
            Ux[m:filled] = 0.0
        self._ubuf[rows] = (Us, m)
        return Us

    def _parameters(self, cm, win, seg, speed: float) -> np.ndarray:
        """The runtime parameters of a segment: its vehicles in the first slots (the others
        empty and far away), the data of its window's units and, with vehicle windows,
        which units each slot sees."""
        K, n = cm.n_vehicles, len(seg.active)
        X0pos = np.full(K, FAR)
        X0pos[:n] = self.plan.X0[list(seg.active)]
        J = cm.vehicle_units
        first = None if J is None else win.selection(seg.vehicle_first, K, J)
        return cm.parameter_vector(speed, X0pos, win.runtime_parameters(), first, np.arange(K) < n)

    def coupled_segment(self, seg) -> None:
        """Vehicles ``seg.active`` and the modes of the segment's girder window together over
        steps [n0, n1); the other modes take the same steps unloaded."""
        plan, act = self.plan, seg.active
        win, cm, chunk = self.kernels[seg.first_unit]
        K = cm.n_vehicles
        nx = self.nxe
        P = self._parameters(cm, win, seg, plan.sc.speed)
        ts, hs, on_grid = plan.timeline.substeps(seg.n0, seg.n1, act)
        j = 0
        while j < len(ts):
            for j, k, tt, hh, U0, Uh, U1 in self._chunk_inputs(ts, hs, j, act, K):
                self._check()
                Xin = np.concatenate([*(self.xv[i] for i in act), np.zeros(nx * (K - len(act))),
                                      win.to_window(self.q), win.to_window(self.qd)])
                extra = [self.delay.weights(tt, hh[0], np.r_[on_grid[j:j + k], np.zeros(CHUNK - k, bool)])] \
                    if self.delay else []
                Xe, Y, G = chunk(Xin, tt[None, :], hh, U0, Uh, U1, P, *extra)  # NumPy in, NumPy out
                self._store_chunk(seg, win, cm, Xe.ravel(), Y, G, ts, hs, on_grid, j, k)
            j += k

    def _read_rows(self, cm, n: int) -> np.ndarray:
        """Rows of the compiled chunk's ``Y`` holding ``plan.read_outputs`` of the first ``n``
        slots, slot after slot (found once per coupled model and slot count)."""
        key = (id(cm), n)
        if key not in self._rows:
            rows = cm.output_rows(self.plan.read_outputs)
            self._rows[key] = np.concatenate([s * cm.n_rec + rows for s in range(n)]) if n else rows[:0]
        return self._rows[key]

    def _store_chunk(self, seg, win, cm, Xe, Y, G, ts, hs, on_grid, j, k) -> None:
        """Record one chunk's steps on the grid, advance the free modes alike and take its
        end state."""
        plan, rec, act, K = self.plan, self.rec, seg.active, cm.n_vehicles
        h, nx, nm, n_read = plan.sc.dt_s, self.nxe, plan.n_modes, len(plan.read_outputs)
        idx, free = win.index, win.free
        keep = np.flatnonzero(on_grid[j:j + k])
        # one gather: the rows the run reads (plan.read_outputs) of the occupied slots' outputs
        Y, G = Y[self._read_rows(cm, len(act))[:, None], keep], G[:, keep]
        if len(free):  # the modes outside the window (none when it holds the layout)
            qf, qdf, Qf, QDDf = win.free_steps.run(self.q[free], self.qd[free], hs[j:j + k])
        if len(keep):
            n = int(round(ts[j + keep[0]] / h))
            for s, i in enumerate(act):
                rec.store_vehicle(i, n, Y[s * n_read:(s + 1) * n_read], owned=True)
            Q, QDD = np.empty((nm, len(keep))), np.empty((nm, len(keep)))
            Q[idx], QDD[idx] = win.pair_from_window(G)
            if len(free):
                Q[free], QDD[free] = Qf[:, keep], QDDf[:, keep]
            rec.store_girder(n, Q, QDD, owned=True)
        self.q[idx], self.qd[idx] = win.pair_from_window(Xe[nx * K:])
        if len(free):
            self.q[free], self.qd[free] = qf, qdf
        for s, i in enumerate(act):
            self.xv[i] = Xe[s * nx:(s + 1) * nx]
        j += k
        n_next = seg.n1 if j >= len(ts) else int(round(ts[j] / h)) + (0 if on_grid[j] else 1)
        for i in act:
            self.done_v[i] = n_next
        done, self.n_girder = n_next - self.n_girder, n_next  # first: a progress callback may raise KeyboardInterrupt
        self.progress(done * (1 + len(act)))
