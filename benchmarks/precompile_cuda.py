"""Compile the CUDA kernels of a training run ahead of time, on a machine without a GPU.

A fresh GPU machine spends minutes compiling the Warp kernels of the env, Newton and MuJoCo Warp before the
first iteration. This script builds the training env on the full grid on the CPU and runs one iteration, so
that every Warp module a run uses is loaded, then compiles each of them for a CUDA architecture with Warp's NVRTC
(``warp.compile_aot_module``) into a kernel cache laid out as Warp's own: ``OUT/<warp version>/<module>/``,
both as CUBIN and as PTX (Warp picks one on the GPU from the driver's version). On the GPU machine, point
Warp at it before the run starts::

    python benchmarks/precompile_cuda.py --out .kernelcache            # here: ~5 minutes on 2 cores, ~50 MiB
    export WARP_CACHE_PATH=$PWD/.kernelcache                          # there, then train as usual

A module whose content differs on the GPU (a kernel built there from device-dependent arguments, or launched
there with another block size) is not in the cache and is compiled there as before.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from afr_newton import quiet_warp

quiet_warp()

import warp as wp  # noqa: E402

from afr_newton.config import TrainCfg  # noqa: E402
from afr_newton.env import FallRecoveryEnv  # noqa: E402
from afr_newton.runner import OnPolicyRunner  # noqa: E402


def loaded_modules() -> list:
    """The Warp modules this process has loaded (compiled) for some device so far."""
    from warp._src.context import user_modules

    return [m for m in user_modules.values() if m.execs]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path(".kernelcache"), help="the cache folder (WARP_CACHE_PATH)")
    p.add_argument("--arch", type=int, default=90, help="CUDA compute capability (90: H100, H200)")
    p.add_argument("--num-envs", type=int, default=16, help="worlds of the CPU run that loads the modules")
    args = p.parse_args()

    cfg = TrainCfg()
    cfg.env.num_envs, cfg.env.device = args.num_envs, "cpu"
    cfg.env.terrain.types = ("all",)
    t0 = time.perf_counter()
    print("compiling kernels for the CPU and running one iteration there (first run: minutes) ...", flush=True)
    runner = OnPolicyRunner(FallRecoveryEnv(cfg.env), cfg, log_dir=None)
    runner.learn(1)
    modules = loaded_modules()
    root = args.out / wp.config.version
    print(f"{len(modules)} modules loaded in {time.perf_counter() - t0:.0f} s; compiling them for sm_{args.arch} "
          f"into {root}", flush=True)
    t1 = time.perf_counter()
    for k, m in enumerate(modules, 1):
        module_dir = root / m.get_module_identifier()
        for use_ptx in (False, True):
            wp.compile_aot_module(m, arch=args.arch, module_dir=module_dir, use_ptx=use_ptx)
        if k % 10 == 0 or k == len(modules):
            print(f"  {k} / {len(modules)} modules, {time.perf_counter() - t1:.0f} s", flush=True)
    files = [f for f in root.rglob("*") if f.is_file()]
    size = sum(f.stat().st_size for f in files) / 2**20
    print(f"| modules | files | size [MiB] | arch | compile [s] |\n|---|---|---|---|---|\n"
          f"| {len(modules)} | {len(files)} | {size:.1f} | sm_{args.arch} | {time.perf_counter() - t1:.0f} |")


if __name__ == "__main__":
    main()
