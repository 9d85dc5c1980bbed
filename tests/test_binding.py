"""The private binding adaptid.observer._core: every size argument is checked (a bad one
raises, never crashes the interpreter), and one Observer shared by two threads either gives
the sequential results or raises RuntimeError.

Calls that could crash run in a child process, so that a crash is a failing test and not
the end of pytest. The child loads only the extension and the standard library (its
buffers are array.array and bytearray), so each one costs some tens of milliseconds.
"""

from __future__ import annotations

import builtins
import subprocess
import sys
import textwrap
import threading

import numpy as np
import pytest
from test_engine import paper_spec

from adaptid.observer import compiled
from adaptid.observer.observer import Observer

native = pytest.importorskip("adaptid.observer._core")

BUSY = "this Observer is being run by another thread; give each thread its own Observer"
SCALARS = "n m p q integrator u2 measured projection gain_kind kappa theta_max epsilon limit klen".split()
ARRAYS = "A_H L B_bar P G_u2 K row col x0_hat P_tilde Q".split()


def _prelude(extension: str | None = None) -> str:
    """Child code: the extension as `core` (the installed one, or the file given), buffer
    makers d/i32/u8, and args(**changes): Core's arguments for the paper's system (n = p = 2,
    m = 1, q = 6, diagonal gain)."""
    scalars, arrays = compiled.config_arrays(paper_spec())
    values = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in zip(SCALARS, scalars)}
    bufs = {k: ("i" if a.dtype == np.int32 else "d", a.tolist()) for k, a in zip(ARRAYS, arrays)}
    return textwrap.dedent(
        f"""
        import importlib.machinery, importlib.util, sys
        from array import array
        _loader = importlib.machinery.ExtensionFileLoader("_core", {extension or native.__file__!r})
        core = importlib.util.module_from_spec(importlib.util.spec_from_loader("_core", _loader))
        _loader.exec_module(core)

        def d(k, v=0.0):
            return array("d", [v]) * k

        def i32(*v):
            return array("i", v)

        def u8(k):
            return bytearray(k)

        SCALARS, ARRAYS = {values!r}, {bufs!r}

        def args(**changes):
            a = dict(SCALARS)
            a.update({{k: array(*v) for k, v in ARRAYS.items()}})
            a.update(changes)
            return [a[k] for k in {SCALARS + ARRAYS!r}]
        """
    )


PRELUDE = _prelude()


def child(code: str, timeout: float = 60) -> subprocess.CompletedProcess:
    src = PRELUDE + textwrap.dedent(code)
    return subprocess.run([sys.executable, "-c", src], capture_output=True, text=True, timeout=timeout)


def in_child(code: str) -> None:
    """Run code in a child process and raise here the built-in exception it raised there.
    A child killed by a signal (a crash) fails the test."""
    wrapped = "try:\n" + textwrap.indent(textwrap.dedent(code), "    ") + (
        "\nexcept Exception as e:\n    print(type(e).__name__)\n    print(str(e).replace(chr(10), ' '))\n"
    )
    res = child(wrapped)
    if res.returncode < 0:
        pytest.fail(f"the call crashed the interpreter (signal {-res.returncode}): {code.strip()}")
    if res.returncode != 0:
        pytest.fail(f"the child failed:\n{res.stderr}")
    lines = res.stdout.splitlines()
    if lines:
        raise getattr(builtins, lines[0], RuntimeError)(lines[1] if len(lines) > 1 else "")


GOOD = "good = core.Core(*args())\n"
RUN_IN = "d(3), d(6), d(6), d(3)"  # t, y, y_f, u of N = 3 samples for the good core
RUN_OUT = "d(6), d(18), d(6)"  # x_out, theta_out, error_out (flags_out follows)

BAD_SIZES = {
    # Core: the gain's length against its kind, and the dimensions
    "K shorter than q (diagonal)": ("core.Core(*args(K=d(5, 40.0), klen=5))", ValueError, "klen"),
    "K of the diagonal for a dense gain": ("core.Core(*args(gain_kind=2))", ValueError, "klen must be 36"),
    "K of the diagonal for row blocks": ("core.Core(*args(gain_kind=1))", ValueError, "klen must be 18"),
    "klen not the length of K": ("core.Core(*args(klen=6, K=d(7, 40.0)))", ValueError, "K"),
    "klen negative": ("core.Core(*args(klen=-1))", ValueError, "klen"),
    "unknown gain_kind": ("core.Core(*args(gain_kind=3))", ValueError, "gain_kind"),
    "n = 0": ("core.Core(*args(n=0))", ValueError, "n must"),
    "n huge": ("core.Core(*args(n=2**31 - 1))", ValueError, "n must"),
    "m huge": ("core.Core(*args(m=2**31 - 1))", ValueError, "m must"),
    "p > n": ("core.Core(*args(p=3))", ValueError, "p must"),
    "q > p (p + m)": ("core.Core(*args(q=7, row=i32(0, 0, 0, 1, 1, 1, 1), col=i32(0, 1, 2, 0, 1, 2, 2)))", ValueError, "q must"),
    "row shorter than q": ("core.Core(*args(row=i32(0, 0, 0, 1, 1)))", ValueError, "row"),
    # Core.run, step, get_state, set_state
    "run: N negative": (GOOD + "good.run(-1, d(0), d(0), d(0), d(0), d(0), d(0), d(0), u8(0))", ValueError, "N must"),
    "run: N * q overflows": (GOOD + "good.run(2**61, d(0), d(0), d(0), d(0), d(0), d(0), d(0), u8(0))", OverflowError, "N"),
    "run: y too short": (GOOD + f"good.run(3, d(3), d(5), d(6), d(3), {RUN_OUT}, u8(3))", ValueError, "y"),
    "run: flags_out too short": (GOOD + f"good.run(3, {RUN_IN}, {RUN_OUT}, u8(2))", ValueError, "flags_out"),
    "run: flags_out not bytes": (GOOD + f"good.run(3, {RUN_IN}, {RUN_OUT}, d(3))", TypeError, "flags_out"),
    "step: u too short": (GOOD + "good.step(0.0, d(2), d(2), d(0), d(2), d(6))", ValueError, "u"),
    "get_state: out too short": (GOOD + "good.get_state(d(3))", ValueError, "state"),
    "set_state: state too long": (GOOD + "good.set_state(d(99))", ValueError, "state"),
    # lti
    "lti: (N - 1) n overflows (the issue's call)": ("core.lti(1, 2**61 + 2, d(1), d(1), d(1), d(2))", OverflowError, "N"),
    "lti: n so large that n n overflowed": ("core.lti(2**61, 1, d(0), d(0), d(0), d(0))", ValueError, "n must"),
    "lti: n = 0": ("core.lti(0, 3, d(0), d(0), d(0), d(0))", ValueError, "n must"),
    "lti: N = 0": ("core.lti(1, 0, d(1), d(0), d(1), d(0))", ValueError, "N must"),
    "lti: w too short": ("core.lti(2, 3, d(4), d(3), d(2), d(6))", ValueError, "w"),
    # csv_rows
    "csv_rows: a 1-d buffer": ("core.csv_rows(d(3), 12)", ValueError, "2-d float64"),
    "csv_rows: ints": ("core.csv_rows(memoryview(i32(1, 2)).cast('B').cast('i', [1, 2]), 12)", ValueError, "float64"),
    "csv_rows: digits 0": ("core.csv_rows(memoryview(d(2)).cast('B').cast('d', [1, 2]), 0)", ValueError, "digits"),
    "csv_rows: digits 18": ("core.csv_rows(memoryview(d(2)).cast('B').cast('d', [1, 2]), 18)", ValueError, "digits"),
    "csv_rows: not contiguous": ("import numpy\ncore.csv_rows(numpy.zeros((3, 4))[:, ::2], 12)", ValueError, "contiguous"),
}


def test_the_child_sees_the_binding():
    """The prelude's arguments make a working Core, and a good run raises nothing."""
    in_child(GOOD + f"assert good.run(3, array('d', [0, 1, 2]), d(6), d(6), d(3), {RUN_OUT}, u8(3)) == (0, 3)")


@pytest.mark.parametrize("call, exc, match", list(BAD_SIZES.values()), ids=list(BAD_SIZES))
def test_a_bad_size_raises_and_does_not_crash(call, exc, match):
    with pytest.raises(exc, match=match):
        in_child(call)


FUZZ = """
import random
rng = random.Random(SEED)
EDGES = [-2**63, -2**31, -1, 0, 1, 2, 3, 6, 7, 18, 36, 2**14, 2**14 + 1, 2**31 - 1, 2**31, 2**32 + 1,
         2**60 + 1, 2**61, 2**61 + 2, 2**62, 2**63 - 1]
errors = (ValueError, OverflowError, TypeError, RuntimeError, MemoryError)

def size():
    return rng.choice(EDGES) if rng.random() < 0.6 else rng.randint(0, 40)

def buf(count, kind="d"):
    # half the time the length that a size check with wrapping 64-bit arithmetic accepts
    width = 1 if kind == "B" else 4 if kind == "i" else 8
    wrapped = (count * width) % 2**64
    k = wrapped // width if rng.random() < 0.5 and wrapped < 64 * width else rng.randint(0, 40)
    if kind == "i":
        return array("i", [rng.randint(-1, 3) for _ in range(k)])
    return u8(k) if kind == "B" else d(k, rng.choice([1.0, 40.0, -10.0]))

def core_args():
    a = args()
    for _ in range(rng.randint(1, 3)):
        a[rng.randrange(14)] = size() if rng.random() < 0.7 else rng.randint(0, 3)
    n, m, p, q, klen = a[0], a[1], a[2], a[3], a[13]
    counts = [n * n, n * p, n * m, p * p, n * p, klen, q, q, n, n * n, n * n]
    return a[:14] + [buf(c, "i" if j in (6, 7) else "d") if rng.random() < 0.7 else a[14 + j] for j, c in enumerate(counts)]

def run_args():
    N = size()
    counts = [N, 2 * N, 2 * N, N, 2 * N, 6 * N, 2 * N]
    return [N] + [buf(c) for c in counts] + [buf(N, "B")]

def lti_args():
    n, N = size(), size()
    return [n, N] + [buf(c) for c in (n * n, (N - 1) * n, n, N * n)]

good = core.Core(*args())
for i in range(CALLS):
    which = rng.randrange(6)
    try:
        if which == 0:
            core.Core(*core_args())
        elif which == 1:
            good.run(*run_args())
        elif which == 2:
            good.step(rng.random(), *[buf(rng.choice([1, 2, 6])) for _ in range(5)])
        elif which == 3:
            good.get_state(buf(15)) if rng.random() < 0.5 else good.set_state(buf(15))
        elif which == 4:
            core.lti(*lti_args())
        else:  # csv_rows: any shape, any digits, the values of every kind
            r, c = rng.randint(0, 30), rng.randint(0, 30)
            vals = array("d", [rng.choice([0.0, -0.0, 1e308, -5e-324, float("nan"), float("inf"), rng.random() * 10 ** rng.randint(-300, 300)]) for _ in range(r * c)])
            out = core.csv_rows(memoryview(vals).cast("B").cast("d", [r, c]), rng.choice([1, 12, 17, 0, 18, -1, 2**31]))
            assert out.count(b"\\n") == r or c == 0
    except errors:
        pass
print("done")
"""


@pytest.fixture(scope="module")
def sanitized(tmp_path_factory) -> tuple[str, dict, str]:
    """The extension compiled with AddressSanitizer (the binding also with UBSan; the C core's
    own tests run it under both in make test), the environment that loads their runtime into
    an interpreter built without them, and the compiler."""
    import os
    import shutil
    import sysconfig
    from pathlib import Path

    folder = tmp_path_factory.mktemp("asan")
    root = Path(__file__).resolve().parents[1]
    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    assert cc, "no C compiler: make test builds the C core and needs one"
    flags = ["-fPIC", "-O0", "-g", "-fno-omit-frame-pointer", "-I", str(root / "core" / "include"), "-I", sysconfig.get_paths()["include"]]
    objs = []
    for src, extra in ((root / "src" / "adaptid" / "observer" / "_core.c", ["-fsanitize=address,undefined", "-fno-sanitize-recover=all"]),
                       (root / "core" / "src" / "adaptid.c", ["-fsanitize=address"])):
        objs.append(str(folder / (src.stem + ".o")))
        subprocess.run([cc, "-c", *flags, *extra, str(src), "-o", objs[-1]], check=True)
    so = str(folder / ("_core" + sysconfig.get_config_var("EXT_SUFFIX")))
    subprocess.run([cc, "-shared", "-fsanitize=address,undefined", *objs, "-lm", "-o", so], check=True)
    asan = subprocess.run([cc, "-print-file-name=libasan.so"], capture_output=True, text=True, check=True).stdout.strip()
    assert os.path.isabs(asan), f"{cc} has no AddressSanitizer runtime (libasan.so)"
    env = dict(os.environ, LD_PRELOAD=asan, PYTHONMALLOC="malloc", ASAN_OPTIONS="detect_leaks=0:exitcode=86",
               UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1:exitcode=87")
    return so, env, cc


def test_fuzz_of_the_binding_under_sanitizers(sanitized):
    """The size fuzz against the extension built with AddressSanitizer and UBSan: a read or
    write past a buffer that does not crash the plain build (or undefined arithmetic) ends
    the child with the sanitizer's report here."""
    so, env, _ = sanitized
    src = _prelude(so) + textwrap.dedent(FUZZ.replace("SEED", "20261217").replace("CALLS", "3000"))
    src += "\ngood = core.Core(*args())\nx = d(6); th = d(18); e = d(6)\nprint(good.run(3, array('d', [0, 1, 2]), d(6), d(6), d(3), x, th, e, u8(3)))\n"
    res = subprocess.run([sys.executable, "-c", src], capture_output=True, text=True, timeout=600, env=env)
    assert "ERROR: AddressSanitizer" not in res.stderr and "runtime error" not in res.stderr, res.stderr[-4000:]
    assert res.returncode == 0 and res.stdout.splitlines()[-2:] == ["done", "(0, 3)"], (res.returncode, res.stderr[-4000:])


def test_the_sanitizers_are_live_in_that_child(sanitized, tmp_path):
    """The same flags and environment catch a write past a heap buffer (a probe library
    built beside the extension): a clean fuzz above means no such write, not a blind eye."""
    so, env, cc = sanitized
    probe = tmp_path / "probe.c"
    probe.write_text("#include <stdlib.h>\nint probe(int k) { char *p = malloc(8); p[k] = 1; int r = p[0]; free(p); return r; }\n")
    subprocess.run([cc, "-shared", "-fPIC", "-O0", "-fsanitize=address,undefined", str(probe), "-o", str(tmp_path / "probe.so")], check=True)
    call = "import ctypes\nlib = ctypes.CDLL(%r)\nprint(lib.probe(%d))\n"
    ok = subprocess.run([sys.executable, "-c", _prelude(so) + call % (str(tmp_path / "probe.so"), 7)], capture_output=True, text=True, timeout=120, env=env)
    assert ok.returncode == 0, ok.stderr[-2000:]
    bad = subprocess.run([sys.executable, "-c", _prelude(so) + call % (str(tmp_path / "probe.so"), 8)], capture_output=True, text=True, timeout=120, env=env)
    assert bad.returncode == 86 and "heap-buffer-overflow" in bad.stderr, (bad.returncode, bad.stderr[-2000:])


def test_fuzz_of_the_size_arguments():
    """A few hundred calls with random sizes (edges of the integer types among them) and
    buffer lengths (often the ones that an overflowing size check accepts): each raises
    or works, and the child ends normally."""
    res = child(FUZZ.replace("SEED", "20240611").replace("CALLS", "600"))
    assert res.returncode >= 0, f"the fuzz crashed the interpreter (signal {-res.returncode})"
    assert res.returncode == 0 and res.stdout.strip() == "done", res.stderr


# -- threads ---------------------------------------------------------------------------------


def _in_two_threads(job, repeats: int) -> list:
    """job() `repeats` times in each of two threads started together; the outcomes, each a
    result or the exception raised."""
    start, outs = threading.Barrier(2), [[], []]

    def worker(out):
        start.wait()
        for _ in range(repeats):
            try:
                out.append(job())
            except Exception as e:  # noqa: BLE001 - the test looks at it
                out.append(e)

    threads = [threading.Thread(target=worker, args=(o,)) for o in outs]
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)  # the threads take turns often, also between Python-level steps
    try:
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    finally:
        sys.setswitchinterval(interval)
    return outs[0] + outs[1]


def _assert_sequential_or_busy(outcomes, same) -> None:
    for out in outcomes:
        if isinstance(out, Exception):
            assert isinstance(out, RuntimeError) and str(out) == BUSY, repr(out)
        else:
            assert same(out), "a run in two threads at once differs from the sequential run"


@pytest.mark.parametrize("backend, N", [("c", None), ("numpy", 300)])
def test_two_threads_on_one_observer(paper_noise_free, backend, N):
    """Each run of a shared Observer from two threads at once gives the sequential results
    or raises RuntimeError (the C core alone guards only its run, not the Python steps and
    the prefilter around it)."""
    sim = paper_noise_free
    t, y, u = sim.t[:N], sim.y[:N], sim.u[:N]
    obs = Observer(paper_spec(), backend=backend)
    ref = obs.run(t, y, u)

    def same(res):
        return np.array_equal(res.x_hat, ref.x_hat) and np.array_equal(res.theta, ref.theta)

    _assert_sequential_or_busy(_in_two_threads(lambda: obs.run(t, y, u), 10 if backend == "c" else 2), same)
    assert same(obs.run(t, y, u))  # the observer is still fine


def test_core_refuses_a_call_during_a_run_in_another_thread(paper_noise_free):
    """The binding itself: Core.run releases the GIL, and meanwhile another thread's calls on
    the same Core raise RuntimeError; the run gives the results it gives alone."""
    sim = paper_noise_free
    scalars, arrays = compiled.config_arrays(paper_spec())
    c = native.Core(*scalars, *arrays)
    (n, _, p, q), reps = scalars[:4], 4  # the record four times over (later copies shifted in time): a longer run
    t = np.concatenate([sim.t + k * (sim.t[-1] + sim.t[1]) for k in range(reps)])
    y, u = np.tile(sim.y, (reps, 1)), np.tile(sim.u, (reps, 1))
    N, rec = len(t), [np.ascontiguousarray(a, dtype=np.float64) for a in (t, y, y, u)]

    def run():
        out = [np.zeros((N, k)) for k in (n, q, p)] + [np.zeros(N, dtype=np.uint8)]
        c.reset()
        return c.run(N, *rec, *out), out

    ref = run()
    assert ref[0] == (compiled.OK, N)
    refused = []
    for _ in range(3):
        meddling, finished = threading.Event(), threading.Event()

        def meddle():
            for _ in range(1_000_000):
                meddling.set()
                if finished.is_set():
                    return
                try:
                    c.reset()
                    c.get_state(np.zeros(c.state_size()))
                except RuntimeError as e:
                    refused.append(str(e))

        th = threading.Thread(target=meddle)
        th.start()
        meddling.wait()
        try:
            res = run()
        finally:
            finished.set()
            th.join()
        assert res[0] == ref[0] and all(np.array_equal(a, b) for a, b in zip(res[1], ref[1]))
    assert refused and set(refused) == {BUSY}  # the other thread did get in during a run, and was refused


def test_each_thread_with_its_own_copy_runs_freely(paper_noise_free):
    """Copies do not share the guard: two threads, each with its own copy, never refuse."""
    sim = paper_noise_free
    obs = Observer(paper_spec())
    ref = obs.run(sim.t, sim.y, sim.u)
    copies = iter([obs.copy(), obs.copy()])
    mine = threading.local()

    def job():
        if not hasattr(mine, "obs"):
            mine.obs = next(copies)
        return mine.obs.run(sim.t, sim.y, sim.u)

    for res in _in_two_threads(job, 5):
        assert not isinstance(res, Exception), repr(res)
        assert np.array_equal(res.x_hat, ref.x_hat) and np.array_equal(res.theta, ref.theta)
