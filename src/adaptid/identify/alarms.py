"""Change alarms online: a test of the observer's estimates against their own spread.

:class:`ChangeAlarm` follows the estimates theta_k of a stream (Eq. 4 / Eq. 15, the blocks of
Observer.feed or ``adaptid stream --alarms``) and raises an alarm when an entry has moved away
from where it stood by more than its estimates wander when nothing changes:

- theta_bar, the estimates averaged over the observer's memory tau (exponentially, the time
  constant of the parameter error, observer.memory_s; docs/theory.md §20), and a reference
  theta_ref, theta_bar averaged over REFERENCE x tau (a slow drift falls behind it);
- the spread sigma_j of theta_bar_j: half the mean square of theta_bar_j(t) - theta_bar_j(t - LAG
  tau) (the average's own wander, which a slow drift or the start's convergence hardly enters)
  since the reference started (SPREAD x tau before the test is armed), each sample's square at
  most (Z / 2)^2 sigma_j^2 of the last chunk (a change does not widen it), not during a hold, at
  least FLOOR of the entry (a noise-free record), and widened for the few independent samples
  behind it early on (_set_test);
- the statistic z_j = (theta_bar_j - theta_ref_j) / sigma_j: an alarm when some |z_j| exceeds
  Z, naming the entries whose |z_j| exceeds Z / 2 then, with their z. After an alarm the test
  holds for HOLD x tau (the estimates settle on the new values), then the reference starts
  again at theta_bar.

The test is armed (WARMUP + SPREAD) x tau after the first sample: the estimates have converged
from their start and the spread is known. The averages run over a block as
linear filters (the C core's linear recursion, with the interval h of the first samples); the spread's
bound and the state machine change only at chunk boundaries counted from the first sample
(CHUNK samples) and at the alarms, so the alarms do not depend on how the stream is cut into
blocks. With z near Gaussian and its correlation time about 2 tau, Z = 6 gives far less than
one false alarm per 10^4 s of estimates (benchmarks/alarms.py measures it, and the delay).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..simulation.lti import recursion

Z = 6.0  # the alarm's threshold on |z|; the entries named: |z| above Z / 2
REFERENCE = 100.0  # the reference averages over this many memories
SPREAD = 30.0  # memories of the reference phase, which measures the spread before the test is armed
WARMUP = 50.0  # memories after the first sample before the reference starts (the estimates converge from their start)
HOLD = 30.0  # memories after an alarm before the reference starts again
LAG = 6.0  # memories between the two averages whose difference gives the spread
FLOOR = 1e-3  # the spread is at least this share of an entry's size (an entry near 0: of the largest)
CHUNK = 2048  # samples between updates of the spread's bound, counted from the first


@dataclass(frozen=True)
class Alarm:
    """A change: the time, the sample (counted from the first fed), the entries and their z.

    Attributes
    ----------
    t
        the time of the change (s)
    """

    t: float
    sample: int
    entries: tuple[str, ...]
    z: tuple[float, ...]

    def text(self) -> str:
        """The change in words: its time and the entries that moved, with their z."""
        moved = ", ".join(f"{name} ({z:+.1f} sd)" for name, z in zip(self.entries, self.z))
        return f"change at t = {self.t:.6g} s: {moved}"


@dataclass
class ChangeAlarm:
    """The alarm test of a stream's estimates (module docstring). ``names``: the entries of
    theta (ModelStructure.parameter_names()); ``memory_s``: the estimates' memory tau.

    Attributes
    ----------
    alarms
        the changes found so far (Alarm)
    samples
        the samples fed so far
    """

    names: list[str]
    memory_s: float
    alarms: list[Alarm] = field(default_factory=list)
    samples: int = 0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.memory_s) and self.memory_s > 0):
            raise ValueError(f"the alarms need a positive memory, got {self.memory_s}")
        self._h: float | None = None
        self._bar = self._ref = None  # the averages' states (q,)
        self._past = None  # (L, q) the last L values of theta_bar
        self._sum, self._n = None, 0  # the spread's running sum over a reference phase
        self._sd = self._bound = None  # the test's spread and the cap of one sample's square: set at chunk boundaries
        self._phase = "warmup"  # warmup -> reference -> armed -> hold -> reference ...
        self._until = 0.0  # when the warm-up, the reference phase or the hold ends

    @property
    def armed(self) -> bool:
        """True once the spread's bound is known and the test watches for changes."""
        return self._phase == "armed"

    def feed(self, t, theta) -> np.ndarray:
        """The alarms of a block of estimates (t (N,), theta (N, q)): True at each sample that
        raised one (the Alarm itself appended to ``alarms``)."""
        t = np.asarray(t, dtype=float)
        theta = np.asarray(theta, dtype=float).reshape(len(t), -1)
        flags = np.zeros(len(t), dtype=bool)
        if not len(t):
            return flags
        if self._h is None:
            h = float(np.median(np.diff(t[:64]))) if len(t) > 1 else 0.0
            self._h = h if h > 0 else 1e-3 * self.memory_s
            self._bar = theta[0].copy()
            self._past = np.repeat(theta[:1], max(1, int(np.ceil(LAG * self.memory_s / self._h))), axis=0)
            self._until = float(t[0]) + WARMUP * self.memory_s
        a = 0
        while a < len(t):
            b = min(len(t), a + CHUNK - self.samples % CHUNK)  # to the next chunk boundary counted from the first sample
            used, alarm = self._consume(t[a:b], theta[a:b])
            self.samples += used
            a += used
            if alarm:
                flags[a - 1] = True
            if self.samples % CHUNK == 0 and self._phase == "armed":
                self._set_test()
        return flags

    # -- one stretch ------------------------------------------------------------------
    def _ewma(self, x, state, T):
        """x through y_k = c y_(k-1) + (1 - c) x_k, c = exp(-h / T), from y_(-1) = state: (N, q)
        (the C core's linear recursion)."""
        c = float(np.exp(-self._h / T))
        return recursion(c * np.eye(x.shape[1]), (1.0 - c) * x, state)[1:]

    def _set_test(self) -> None:
        """The test's spread from the mean square so far: widened by 1 + 3 / sqrt(nu) for the
        few independent samples behind it (nu = 2 x the time averaged / (LAG tau))."""
        scale = np.maximum(np.abs(self._ref), 1e-3 * float(np.max(np.abs(self._ref))) + 1e-300)
        s2 = np.maximum(self._sum / self._n, (FLOOR * scale) ** 2)
        nu = 2.0 * self._n * self._h / (LAG * self.memory_s)
        self._sd, self._bound = np.sqrt(s2 * (1.0 + 3.0 / np.sqrt(nu))), (Z / 2) ** 2 * s2

    def _consume(self, t, theta) -> tuple[int, bool]:
        """The samples of a stretch up to its first event (a phase's end or an alarm, included)
        or its end: how many were used, and whether the last raised an alarm."""
        tau, T = self.memory_s, REFERENCE * self.memory_s
        Ts = SPREAD * self.memory_s
        bar = self._ewma(theta, self._bar, tau)
        L = len(self._past)
        lagged = np.vstack([self._past, bar])[: len(bar)]
        wander = 0.5 * (bar - lagged) ** 2  # the spread's samples
        if self._bound is not None:
            wander = np.minimum(wander, self._bound)

        def keep(end: int) -> None:  # the state after sample ``end`` of the stretch
            self._bar = bar[end].copy()
            self._past = np.vstack([self._past, bar[: end + 1]])[-L:]

        if self._phase in ("warmup", "hold"):
            k = int(np.searchsorted(t, self._until))
            end = min(k, len(t) - 1)
            keep(end)
            if k >= len(t):
                return len(t), False
            self._ref = bar[k].copy()
            self._phase, self._until = "reference", float(t[k]) + Ts
            self._sum, self._n = np.zeros(len(self._ref)), 0
            return k + 1, False
        ref = self._ewma(bar, self._ref, T)
        if self._phase == "reference":
            k = int(np.searchsorted(t, self._until))
            end = min(k, len(t) - 1)
            keep(end)
            self._ref = ref[end].copy()
            self._sum = self._sum + wander[: end + 1].sum(axis=0)
            self._n += end + 1
            if k >= len(t):
                return len(t), False
            self._phase = "armed"
            self._set_test()
            return k + 1, False
        d = bar - np.vstack([self._ref[None, :], ref[:-1]])  # against the reference before the sample
        z = d / self._sd
        over = np.flatnonzero(np.max(np.abs(z), axis=1) > Z)
        end = int(over[0]) if len(over) else len(t) - 1
        keep(end)
        self._ref = ref[end].copy()
        self._sum = self._sum + wander[: end + 1].sum(axis=0)
        self._n += end + 1
        if not len(over):
            return len(t), False
        zk = z[end]
        named = np.flatnonzero(np.abs(zk) > Z / 2)
        named = named[np.argsort(-np.abs(zk[named]))]
        self.alarms.append(Alarm(float(t[end]), self.samples + end, tuple(self.names[j] for j in named), tuple(float(zk[j]) for j in named)))
        self._phase, self._until = "hold", float(t[end]) + HOLD * tau
        return end + 1, True
