"""Run the CPU-sensitive tests under each floating-point kernel this CPU can execute; print a table.

Machines differ in the kernels their libraries pick: OpenBLAS (numpy's BLAS) by CPU family, ATen's
vectorised loops (torch) by instruction set, MKL (torch's BLAS) by vendor. ``OPENBLAS_CORETYPE``
and ``ATEN_CPU_CAPABILITY`` make this machine run another machine's kernels, so a test that holds
under every one of them holds on those machines too. The tests run are those marked ``cross_cpu``
(``pytest -m cross_cpu``): the published models' 1,000-trial tests and every test whose outcome
rides a training trajectory. Each variant runs the same pytest selection in its own process; a
variant whose kernel needs an instruction set this CPU lacks is skipped, with the reason.

The fingerprint column hashes three probes: a float32 matrix product through numpy (OpenBLAS), a
``uniform_`` through torch (ATen's vectorised loops) and the same product through torch (MKL).
Where it differs from the default row, the variant really ran other kernels; a variant whose
fingerprint equals one already run (OPENBLAS_CORETYPE=Zen on a Zen CPU is the default) is listed
as the same kernels and not run again, unless ``--all``.

    python scripts/kernel_matrix.py                 # every variant, two at a time
    python scripts/kernel_matrix.py --jobs 1 --variants Prescott,aten-default -- -k published
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass
class Variant:
    """One set of kernels: environment variables and the CPU flags those kernels execute."""

    name: str
    env: dict[str, str] = field(default_factory=dict)
    needs: tuple[str, ...] = ()


VARIANTS = [
    Variant("default"),
    Variant("Prescott", {"OPENBLAS_CORETYPE": "Prescott"}, ("pni",)),  # SSE3 is "pni" in /proc/cpuinfo
    Variant("Nehalem", {"OPENBLAS_CORETYPE": "Nehalem"}, ("sse4_2",)),
    Variant("Sandybridge", {"OPENBLAS_CORETYPE": "Sandybridge"}, ("avx",)),
    Variant("Haswell", {"OPENBLAS_CORETYPE": "Haswell"}, ("avx2", "fma")),
    Variant("Zen", {"OPENBLAS_CORETYPE": "Zen"}, ("avx2", "fma")),
    Variant("SkylakeX", {"OPENBLAS_CORETYPE": "SkylakeX"}, ("avx512f", "avx512bw", "avx512vl")),
    Variant("Cooperlake", {"OPENBLAS_CORETYPE": "Cooperlake"}, ("avx512_bf16",)),
    Variant("aten-default", {"ATEN_CPU_CAPABILITY": "default"}),
    # Not asked for by name, but torch's BLAS: MKL's code path of a CPU without AVX (training only).
    Variant("mkl-compatible", {"MKL_CBWR": "COMPATIBLE"}),
]

FINGERPRINT = """
import hashlib, numpy as np, torch
rng = np.random.default_rng(0)
a, b = rng.standard_normal((64, 257)).astype(np.float32), rng.standard_normal((257, 64)).astype(np.float32)
torch.manual_seed(0)
probes = [a @ b, torch.empty(4099).uniform_(-0.3, 0.3).numpy(), (torch.from_numpy(a) @ torch.from_numpy(b)).numpy()]
print("/".join(hashlib.md5(x.tobytes()).hexdigest()[:4] for x in probes))
"""


def cpu_flags() -> set[str]:
    """The instruction-set flags of this CPU (/proc/cpuinfo)."""
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def fingerprint(variant: Variant) -> str:
    """The variant's three probe hashes (see the module docstring)."""
    out = subprocess.run([sys.executable, "-c", FINGERPRINT], env={**os.environ, **variant.env},
                         capture_output=True, text=True, check=False)
    return out.stdout.strip() or "?"


def run_variant(variant: Variant, pytest_args: list[str], out_dir: Path) -> dict:
    """The variant's pytest outcome (counts, failed test ids, minutes)."""
    env = {**os.environ, **variant.env}
    junit = out_dir / f"{variant.name}.xml"
    start = time.perf_counter()
    with (out_dir / f"{variant.name}.log").open("w") as log:
        code = subprocess.run([sys.executable, "-m", "pytest", "-m", "cross_cpu", "-q", "-p", "no:cacheprovider",
                               f"--junitxml={junit}", *pytest_args], cwd=ROOT, env=env, stdout=log,
                              stderr=subprocess.STDOUT, check=False).returncode
    counts = {"passed": 0, "failed": 0, "skipped": 0}
    failed = []
    if junit.is_file():
        for case in ET.parse(junit).getroot().iter("testcase"):
            kinds = {child.tag for child in case}
            if kinds & {"failure", "error"}:
                counts["failed"] += 1
                failed.append(case.get("name", "?"))
            elif "skipped" in kinds:
                counts["skipped"] += 1
            else:
                counts["passed"] += 1
    return {"exit": code, "minutes": (time.perf_counter() - start) / 60,
            "failed_tests": failed, **counts}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2, help="variants run at once (default 2, one per core)")
    parser.add_argument("--variants", default="", help="comma-separated names (default: all)")
    parser.add_argument("--out", type=Path, default=None,
                        help="where the logs and junit files go (default: a temp dir)")
    parser.add_argument("--all", action="store_true", help="also run variants whose fingerprint repeats one run")
    parser.add_argument("pytest_args", nargs="*", help="more pytest arguments, after --")
    args = parser.parse_args(argv)
    chosen = [v for v in VARIANTS if not args.variants or v.name in args.variants.split(",")]
    if not chosen:
        raise SystemExit(f"kernel_matrix: no variant named {args.variants!r}; choose from "
                         f"{', '.join(v.name for v in VARIANTS)}")
    flags = cpu_flags()
    out_dir = args.out or Path(tempfile.mkdtemp(prefix="tdec-kernels-"))
    out_dir.mkdir(parents=True, exist_ok=True)
    runnable = [v for v in VARIANTS if set(v.needs) <= flags]
    prints = {v.name: fingerprint(v) for v in runnable}
    to_run, same_as = [], {}
    for v in runnable:
        twin = next((u.name for u in to_run if prints[u.name] == prints[v.name]), None)
        if v not in chosen:
            continue
        if twin and not args.all:
            same_as[v.name] = twin
        else:
            to_run.append(v)
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        outcomes = dict(zip([v.name for v in to_run],
                            pool.map(lambda v: run_variant(v, args.pytest_args, out_dir), to_run), strict=True))
    print(f"\n{'variant':<13} {'environment':<30} {'blas/aten':<13} {'passed':>6} {'failed':>6} {'skipped':>7} "
          f"{'min':>5}  failed tests")
    for v in chosen:
        env = " ".join(f"{k}={x}" for k, x in v.env.items()) or "(none)"
        if v.name in same_as:
            print(f"{v.name:<13} {env:<30} {prints[v.name]:<13} {'':>6} {'':>6} {'':>7} {'':>5}  "
                  f"the same kernels as {same_as[v.name]} (fingerprint): not run again")
            continue
        if v.name not in outcomes:
            missing = ", ".join(sorted(set(v.needs) - flags))
            print(f"{v.name:<13} {env:<30} {'-':<13} {'':>6} {'':>6} {'':>7} {'':>5}  "
                  f"skipped: this CPU lacks {missing}")
            continue
        o = outcomes[v.name]
        print(f"{v.name:<13} {env:<30} {prints[v.name]:<13} {o['passed']:>6} {o['failed']:>6} {o['skipped']:>7} "
              f"{o['minutes']:>5.1f}  {', '.join(o['failed_tests']) or '-'}")
    print(f"\nlogs and junit files: {out_dir}")
    return 0 if all(o["exit"] == 0 for o in outcomes.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
