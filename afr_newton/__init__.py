"""afr-newton: adaptive fall-recovery controllers for quadrupeds on complex terrain, on NVIDIA Newton.

Data flow (one module per step): ``terrain`` -> ``scene`` (Newton model) -> ``kernels`` (Warp) ->
``env`` -> ``networks`` / ``ppo`` / ``storage`` / ``runner`` -> ``evaluate`` / ``export`` / ``cli``.
Heavy modules are imported on first use, so ``import afr_newton`` stays cheap.
"""

__version__ = "0.1.0"

__all__ = ["FallRecoveryEnv", "config", "default_device", "quiet_warp", "__version__"]


def default_device() -> str:
    """The device runs use when none is given: the first GPU if Warp sees one, else the CPU."""
    import warp as wp

    return "cuda:0" if wp.is_cuda_available() else "cpu"


# What Warp's native library prints at start-up on a machine without an NVIDIA driver: on the CPU that
# is the expected case, not a warning (``--device cuda`` there still fails with its own error).
NO_CUDA_DRIVER = "Could not find or load the NVIDIA CUDA driver"


def quiet_warp() -> None:
    """Keep Warp's start-up banner and per-module load lines out of progress bars and printed tables
    (warnings still show), and start Warp without its no-CUDA-driver warning. Call it before building
    an env (and after setting ``wp.config.kernel_cache_dir``, if you set it)."""
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
    without_native_line(wp.init, NO_CUDA_DRIVER)


def without_native_line(fn, text: str):
    """Call ``fn()`` with file descriptor 2 (stderr, where native libraries print) captured; write
    what it printed back to stderr, less the lines that contain ``text``. Returns ``fn()``'s result."""
    import os
    import sys
    import tempfile

    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:  # no stderr to capture
        return fn()
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            return fn()
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            kept = [line for line in tmp.read().decode(errors="replace").splitlines(keepends=True)
                    if text not in line]
            if kept:
                sys.stderr.write("".join(kept))
                sys.stderr.flush()


def __getattr__(name):
    if name == "FallRecoveryEnv":
        from .env import FallRecoveryEnv

        return FallRecoveryEnv
    if name == "config":
        from . import config

        return config
    raise AttributeError(f"module 'afr_newton' has no attribute {name!r}")
