"""Write a flight-test-like recording of a short-period manoeuvre sequence.

The aircraft: the longitudinal short-period mode (angle of attack alpha, pitch
rate q) of the Boeing commercial aircraft in "Aircraft Pitch: System Modeling",
Control Tutorials for MATLAB and Simulink (U. Michigan), with a trim term b:

    alpha' = -0.313 alpha + 56.7 q + 0.232 de + 0.004
    q'     = -0.0139 alpha - 0.426 q + 0.0203 de - 0.0005     (rad, rad/s, s)

The log runs 75 s at 50 Hz from t = 1200 s (clock time, not 0), in degrees:
three elevator doublets (2 deg, through a 0.1 s actuator lag, so the elevator is
continuous, as a measured one is) at t = 1203, 1228 and 1253 s, with 1 %
(alpha, q) measurement noise, plus 0.05 deg noise on the measured elevator.
Written as Parquet (the columns time, alpha_deg, q_dps, de_deg and a status
word) and as a MATLAB v5 file (one matrix `fdata`, the same columns).

    python examples/flight_test.py OUTDIR
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import scipy.io
import scipy.linalg

A = np.array([[-0.313, 56.7], [-0.0139, -0.426]])
B = np.array([[0.232, 0.004], [0.0203, -0.0005]])  # last column: the trim term (input 1)
RATE = 50.0
T0, DURATION = 1200.0, 75.0
DOUBLETS = (3.0, 28.0, 53.0)  # seconds after T0
AMPLITUDE = np.radians(2.0)
LAG = 0.1  # actuator time constant, s


def elevator_command(t: np.ndarray) -> np.ndarray:
    c = np.zeros_like(t)
    for s in DOUBLETS:
        c += AMPLITUDE * (((t >= s) & (t < s + 1.0)) * 1.0 - ((t >= s + 1.0) & (t < s + 2.0)) * 1.0)
    return c


def simulate(seed: int = 0) -> dict[str, np.ndarray]:
    fine = 20  # sub-steps per sample for the exact zero-order-hold simulation of the command
    h = 1.0 / (RATE * fine)
    tf = np.arange(int(round(DURATION * RATE)) * fine + 1) * h
    cmd = elevator_command(tf)
    # state z = [alpha, q, de]: de' = (cmd - de) / LAG
    Az = np.zeros((3, 3))
    Az[:2, :2] = A
    Az[:2, 2] = B[:, 0]
    Az[2, 2] = -1.0 / LAG
    Bz = np.zeros((3, 2))
    Bz[2, 0] = 1.0 / LAG
    Bz[:2, 1] = B[:, 1]
    M = np.zeros((5, 5))
    M[:3, :3], M[:3, 3:] = Az * h, Bz * h
    E = scipy.linalg.expm(M)
    F, G = E[:3, :3], E[:3, 3:]
    x0 = -np.linalg.solve(A, B[:, 1])  # trimmed: the steady state of the trim term
    z = np.concatenate([x0, [0.0]])
    Z = np.empty((len(tf), 3))
    for k in range(len(tf)):
        Z[k] = z
        z = F @ z + G @ np.array([cmd[k], 1.0])
    Z = Z[::fine]
    t = tf[::fine]
    rng = np.random.default_rng(seed)
    alpha, q, de = Z[:, 0], Z[:, 1], Z[:, 2]
    noise = lambda v: 0.01 * np.std(v) * rng.standard_normal(len(v))  # noqa: E731
    return {
        "time": T0 + t,
        "alpha_deg": np.degrees(alpha + noise(alpha)),
        "q_dps": np.degrees(q + noise(q)),
        "de_deg": np.degrees(de) + 0.05 * rng.standard_normal(len(t)),
        "status": np.zeros(len(t), dtype=np.int32),
    }


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print(__doc__.strip().splitlines()[-1].strip(), file=sys.stderr)
        return 2
    out = Path(argv[0])
    out.mkdir(parents=True, exist_ok=True)
    cols = simulate()
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table(cols), out / "flight_test.parquet")
    scipy.io.savemat(out / "flight_test.mat", {"fdata": np.column_stack([cols[k] for k in ("time", "alpha_deg", "q_dps", "de_deg")])})
    print(f"wrote {out / 'flight_test.parquet'} and {out / 'flight_test.mat'}: {len(cols['time'])} samples")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
