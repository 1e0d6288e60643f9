"""The C step cross-compiled for another architecture, with the vectoriser's report of its hot loops.

    python tools/cross_build.py [--cc aarch64-linux-gnu-gcc] [--march armv8-a] [--dtypes float32 float64]
                                [--vec-bytes 16]

Builds torchagent/native_step.c as torchagent/native.py builds it (the same flags, the target's
instead of this machine's: ``native.build_flags``), with a cross compiler (Debian's
``gcc-aarch64-linux-gnu`` for ARM: NEON's 16-byte vectors), into a temporary folder, and prints
for each dtype the vector width the target gets and which of the hot loops GCC vectorised
(``-fopt-info-vec``): the element forces of uniform water and of a field, the area pass and the
field's velocities. ``combine`` (the bases' block sums) is written in GCC's vector extension and
is vector code by construction; the report checks that its vector operations are not split into
scalars (``-Wvector-operation-performance``). Nothing runs on the target: the library is only
built. Exit status 1 if a hot loop was not vectorised or a vector operation was split, 2 if the
compiler is missing.
"""
from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from torchagent import native  # noqa: E402

HOT = {  # a function of native_step.c -> what its hot loop is, and the text of that loop's line
    "derivative_uniform": ("the element forces, uniform water (eq. 6-12)", "ELEMENT_FORCES(fx, fy, fz)"),
    "field_forces": ("the element forces in a field", "ELEMENT_FORCES(px[e], py[e], pz[e])"),
    "geometry": ("the area pass (s n, s)", "for (int e = 0; e < E; e++) {"),
    "field_velocity": ("the field's velocities (shear, vortex, jet, grid)", "for (int e = 0; e < E; e++) {"),
}


def functions_by_line(source: str) -> list[tuple[int, str]]:
    """``(first line, name)`` of each function defined in ``source``, in order."""
    found = []
    for n, line in enumerate(source.splitlines(), 1):
        m = re.match(r"^(?:static |__attribute__\S* |inline |void |int |real |const )+.*?\b(\w+)\(", line)
        if m and not line.rstrip().endswith(";"):
            found.append((n, m.group(1)))
    return found


def owner(line: int, funcs: list[tuple[int, str]]) -> str:
    name = "?"
    for start, f in funcs:
        if start <= line:
            name = f
    return name


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cc", default="aarch64-linux-gnu-gcc", help="the cross compiler (default %(default)s)")
    ap.add_argument("--march", default="armv8-a", help="its -march (default %(default)s)")
    ap.add_argument("--dtypes", nargs="+", default=["float32", "float64"], choices=["float32", "float64"])
    ap.add_argument("--vec-bytes", type=int, default=None, choices=native.VEC_BYTES,
                    help="force the width (default: the target's own)")
    args = ap.parse_args()
    if not shutil.which(args.cc):
        print(f"cross_build: {args.cc} is not installed (Debian: apt-get install gcc-aarch64-linux-gnu)",
              file=sys.stderr)
        return 2
    cc = [args.cc]
    try:
        target = native.resolve_target(args.march, args.vec_bytes, cc=cc)
    except native._Failed as failed:
        print(f"cross_build: {failed}", file=sys.stderr)
        return 2
    version = subprocess.run([*cc, "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    print(f"{version}\ntarget {target.describe()} ({' '.join(target.flags())})")
    source = native.SOURCE.read_text()
    funcs, lines = functions_by_line(source), source.splitlines()
    bad = 0
    with tempfile.TemporaryDirectory() as tmp:
        for dname in args.dtypes:
            flags = native.build_flags(getattr(torch, dname), target)
            out = Path(tmp) / f"native_step_{dname}.so"
            done = subprocess.run([*cc, *flags, "-fopt-info-vec-optimized", "-Wvector-operation-performance",
                                   "-o", str(out), str(native.SOURCE), "-lm"], capture_output=True, text=True)
            if done.returncode != 0:
                print(f"cross_build: {args.cc} failed for {dname}: {done.stderr.strip()[:500]}", file=sys.stderr)
                return 2
            vectorised: dict[str, set[str]] = {}
            split = []
            for line in done.stderr.splitlines():
                m = re.match(r".*native_step\.c:(\d+):\d+: (?:optimized|note): (.*)", line)
                if m and "vectorized" in m.group(2):
                    how = re.search(r"using (\d+) byte vectors", m.group(2))
                    text = lines[int(m.group(1)) - 1].strip()
                    vectorised.setdefault(owner(int(m.group(1)), funcs), set()).add(
                        (text, f"line {m.group(1)} `{text[:40]}`" + (f" at {how.group(1)} bytes" if how else "")))
                elif "vector operation will be expanded" in line:
                    split.append(line.strip())
            print(f"\n{dname}: {out.stat().st_size:,} bytes, W = {2 * target.vec_bytes // (4 if dname == 'float32' else 8)}"
                  " numbers a block")
            for name, (what, hot) in HOT.items():
                got = vectorised.get(name) or set()
                # the uniform loop is inlined from derivative_of's ELEMENT_FORCES: its lines are there
                got |= vectorised.get("derivative_of", set()) if name == "derivative_uniform" else set()
                shown = sorted({note for text, note in got if text == hot})
                print(f"  {'vectorised' if shown else 'NOT VECTORISED':>14}  {name}: {what}"
                      + (f" ({'; '.join(shown)})" if shown else ""))
                bad += not shown
            print(f"  {'vector code' if not split else 'SPLIT':>14}  combine: the bases' block sums (vector "
                  f"extension){'' if not split else ': ' + split[0]}")
            bad += bool(split)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
