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


def quiet_warp() -> None:
    """Keep Warp's start-up banner and per-module load lines out of progress bars and printed tables
    (warnings still show). Call it before building an env."""
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)


def __getattr__(name):
    if name == "FallRecoveryEnv":
        from .env import FallRecoveryEnv

        return FallRecoveryEnv
    if name == "config":
        from . import config

        return config
    raise AttributeError(f"module 'afr_newton' has no attribute {name!r}")
