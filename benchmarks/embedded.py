"""Footprint of a generated observer on an Arm Cortex-M4F, measured under QEMU (mps2-an386).

    python benchmarks/embedded.py [--write docs/embedded.md]

For each configuration (RK4, u2 on; all entries of [A B] unknown for the full-state ones; the
paper's Section IV.2, and n / 2 copies of its structure, for the partial-state ones; prefilter
"none" but in the one row that has the stream's causal Butterworth) it runs ``adaptid codegen``,
cross-builds the project in float with core/embedded/footprint.c, and measures:

* flash: the observer's code and constants (the symbols of adaptid.c and the generated
  configuration, the libgcc and libm helpers they call, memcpy/memset), without the start-up, the
  footprint program and the example samples; and the whole program's text + data;
* RAM: the observer's static data (the workspace adaptid asks for, the observer, a prefilter's
  state) plus the deepest stack of init, reset and step (painted);
* instructions per sample: QEMU's one-instruction-per-block execution trace (-singlestep -d
  exec,nochain) counted over two runs of 20 and 220 samples, the difference / 200;
* the highest sample rate on a 168 MHz Cortex-M4 at one instruction per cycle (a proxy: with
  floating-point loads and stores a real M4 needs somewhat more cycles than instructions).

Needs arm-none-eabi-gcc, newlib and qemu-system-arm (`make test-embedded` names the packages).
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from importlib.resources import files
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EMB = ROOT / "core" / "embedded"
CPU = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]
BUILDS = {"-O2": ["-O2"], "-Os, small code": ["-Os", "-DADAPTID_SMALL_CODE"]}
NOT_OBSERVER = re.compile(r"^(vectors|Reset_Handler|Fault_Handler|semihost|command_line|adaptid_target_exit|cmdline|argv_|main|put|number|paint"
                          r"|adaptid_model_samples_.*|impure_data|_impure_ptr|__aeabi_[ul]2d|__float(un)?didf|.*errno.*)$")
K1, K2 = 20, 220


def full_config(n: int) -> str:
    text = (files("adaptid") / "examples" / "full_state.toml").read_text()
    text = re.sub(r"\[prefilter\].*?\n\n", '[prefilter]\nmethod = "none"\n\n', text, flags=re.S)
    text = text.split("[truth]")[0]
    zeros = "[" + ", ".join("[" + ", ".join(["0.0"] * n) + "]" for _ in range(n)) + "]"
    text = re.sub(r"^n = 2", f"n = {n}", text, flags=re.M)
    text = re.sub(r"^p = 2", f"p = {n}", text, flags=re.M)
    text = re.sub(r"^A = .*$", f"A = {zeros}", text, flags=re.M)
    text = re.sub(r"^B = .*$", "B = [" + ", ".join(["[0.0]"] * n) + "]", text, flags=re.M)
    text = re.sub(r"^x0_hat = .*$", "x0_hat = [" + ", ".join(["0.0"] * n) + "]", text, flags=re.M)
    text = re.sub(r"^outputs = .*$", "outputs = [" + ", ".join(f'"x{i + 1}"' for i in range(n)) + "]", text, flags=re.M)
    return text


def partial_config(n: int) -> str:
    """The paper's Section IV.2 for n = 2; for larger n, n / 2 copies of its structure side by side:
    the first p = n / 2 states measured, their rows of A and B unknown over the measured states
    and the input, A = [[A1, I], [-4 I, -2 I]], B = [B1; 2]."""
    text = (files("adaptid") / "examples" / "partial_state.toml").read_text()
    text = re.sub(r"\[prefilter\].*?\n\n", '[prefilter]\nmethod = "none"\n\n', text, flags=re.S)
    text = text.split("[truth]")[0]
    if n == 2:
        return text
    p = n // 2
    A = [[0.0] * n for _ in range(n)]
    for i in range(p):
        A[i][p + i] = 1.0
        A[p + i][i] = -4.0
        A[p + i][p + i] = -2.0
    mat = lambda rows: "[" + ", ".join("[" + ", ".join(repr(v) for v in r) + "]" for r in rows) + "]"
    text = re.sub(r"^n = 2", f"n = {n}", text, flags=re.M)
    text = re.sub(r"^p = 1", f"p = {p}", text, flags=re.M)
    text = re.sub(r"^A = .*$", f"A = {mat(A)}", text, flags=re.M)
    text = re.sub(r"^B = .*$", "B = " + mat([[0.0]] * p + [[2.0]] * p), text, flags=re.M)
    text = re.sub(r"^unknown_A = .*$", "unknown_A = " + mat([[1] * p + [0] * p] * p + [[0] * n] * p), text, flags=re.M)
    text = re.sub(r"^unknown_B = .*$", "unknown_B = " + mat([[1]] * p + [[0]] * p), text, flags=re.M)
    text = re.sub(r"^x0_hat = .*$", "x0_hat = [" + ", ".join(["0.0"] * n) + "]", text, flags=re.M)
    text = re.sub(r"^outputs = .*$", "outputs = [" + ", ".join(f'"x{i + 1}"' for i in range(p)) + "]", text, flags=re.M)
    return text


def sh(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, check=True, capture_output=True, text=True, **kw)


def _bytes(nm: str, kinds: str) -> int:
    """Bytes of the observer's symbols of these nm kinds: the union of their address ranges, so that
    aliases (__aeabi_dadd, __adddf3) and entries into one another (__aeabi_dsub 4 bytes before
    __aeabi_dadd) count once."""
    spans = []
    for line in nm.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[2] in kinds and not NOT_OBSERVER.match(parts[3]):
            a = int(parts[0], 16) & ~1
            spans.append((a, a + int(parts[1], 16)))
    total, end = 0, -1
    for a, b in sorted(spans):
        if b > end:
            total += b - max(a, end)
            end = b
    return total


def measure(name: str, toml: str, work: Path) -> dict:
    cfg = work / f"{name}.toml"
    cfg.write_text(toml)
    proj = work / name
    sh([sys.executable, "-m", "adaptid", "codegen", str(cfg), "--out", str(proj)])
    fixed = re.search(r"(-DADAPTID_FIXED_N=\d+ -DADAPTID_FIXED_P=\d+ -DADAPTID_FIXED_M=\d+)", (proj / "Makefile").read_text()).group(1).split()
    row = {"name": name}
    for label, opt in BUILDS.items():
        elf = work / f"{name}{opt[0]}.elf"
        sh(["arm-none-eabi-gcc", *CPU, *opt, "-std=c99", "-Wall", "-Wextra", "-Werror", "-DADAPTID_FLOAT", "-DADAPTID_NO_STDIO", *fixed,
            "-ffunction-sections", "-fdata-sections", f"-I{proj}", "-Wl,--gc-sections", "-nostartfiles", "-T", str(EMB / "mps2-an386.ld"),
            "--specs=nosys.specs", str(EMB / "startup.c"), str(EMB / "footprint.c"), str(proj / "adaptid_model.c"), str(proj / "adaptid.c"),
            "-lm", "-o", str(elf)])
        text, data, _ = map(int, sh(["arm-none-eabi-size", str(elf)]).stdout.splitlines()[1].split()[:3])
        nm = sh(["arm-none-eabi-nm", "-S", "--size-sort", str(elf)]).stdout
        observer = _bytes(nm, "tTrRWw")
        static = _bytes(nm, "bBdD")  # the workspace, the observer struct, the prefilter's state
        counts = []
        for k in (K1, K2):
            log = work / f"{name}.log"
            run = sh(["qemu-system-arm", "-M", "mps2-an386", "-cpu", "cortex-m4", "-nographic", "-monitor", "none", "-serial", "none",
                      "-semihosting-config", f"enable=on,target=native,arg=fp,arg={k}", "-kernel", str(elf),
                      "-singlestep", "-d", "exec,nochain", "-D", str(log)])
            with open(log, "rb") as f:
                counts.append(sum(chunk.count(b"Trace ") for chunk in iter(lambda: f.read(1 << 20), b"")))
            log.unlink()
            got = dict(re.findall(r"(\w+)=(\d+)", run.stdout + run.stderr))
            if got.get("refused") != "0":
                raise SystemExit(f"{name}: the footprint run refused samples: {(run.stdout + run.stderr).strip()}")
        per = (counts[1] - counts[0]) / (K2 - K1)
        row[label] = {"flash_observer": observer, "flash_total": text + data, "workspace": int(got["workspace"]),
                      "static": static, "stack": int(got["stack"]), "instructions": per, "rate_khz": 168e6 / per / 1e3}
    return row


def table(rows: list[dict]) -> str:
    out = []
    for label in BUILDS:
        out += [f"**{label}** (`{' '.join(BUILDS[label])}`, float, `-ffunction-sections -fdata-sections -Wl,--gc-sections`)", "",
                "| configuration | flash, observer (B) | flash, whole program (B) | workspace (B) | static RAM, all (B) | stack (B) | RAM (B) | instructions / sample | samples / s at 168 MHz |",
                "|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            m = r[label]
            out.append(f"| {r['name']} | {m['flash_observer']} | {m['flash_total']} | {m['workspace']} | {m['static']} | {m['stack']} | "
                       f"{m['static'] + m['stack']} | {m['instructions']:.0f} | {m['rate_khz']:.0f} k |")
        out.append("")
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--write", default=None, metavar="FILE", help="rewrite the measured section of this Markdown file")
    args = ap.parse_args()
    for tool in ("arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-nm", "qemu-system-arm"):
        if shutil.which(tool) is None:
            raise SystemExit(f"embedded.py: {tool} not found (apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm)")
    configs = []
    for n in (2, 4, 8):
        configs.append((f"full state, n = {n} (q = {n * (n + 1)})", full_config(n)))
        configs.append((f"partial state, n = {n}, p = {n // 2} (q = {(n // 2) * (n // 2 + 1)}" + (", paper IV.2)" if n == 2 else ")"),
                        partial_config(n)))
    configs.insert(1, ("full state, n = 2, causal prefilter (4th order, y and u)",
                       full_config(2).replace('[prefilter]\nmethod = "none"', '[prefilter]\nmethod = "causal-butterworth"\ncutoff_hz = 2.0\norder = 4')))
    with tempfile.TemporaryDirectory() as d:
        rows = [measure(re.sub(r"\W+", "_", name).strip("_"), toml, Path(d)) for name, toml in configs]
    for r, (name, _) in zip(rows, configs):
        r["name"] = name
    text = table(rows)
    print(text)
    if args.write:
        path = Path(args.write)
        doc = path.read_text()
        start, end = "<!-- embedded.py: begin -->", "<!-- embedded.py: end -->"
        if start not in doc or end not in doc:
            raise SystemExit(f"{path}: no {start} ... {end} section to rewrite")
        head, rest = doc.split(start, 1)
        path.write_text(head + start + "\n" + text + "\n" + end + rest.split(end, 1)[1])
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
