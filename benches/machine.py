"""What every Python bench prints first: the CPU (model, vector extensions, cores),
the Rust core's SIMD path and torch's CPU capability, so no figure travels without
the machine it was measured on."""

from __future__ import annotations

import os
import platform


def cpu_name() -> str:
    """`"<model> (<avx512f, avx2, fma present>), <n> cores"`."""
    try:
        with open("/proc/cpuinfo") as handle:
            info = handle.read()
    except OSError:
        return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    lines = info.splitlines()
    name = next(
        (line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")),
        platform.machine(),
    )
    flags = next((line for line in lines if line.startswith(("flags", "Features"))), "")
    ext = [f for f in ("avx512f", "avx2", "fma", "neon", "asimd") if f" {f}" in flags]
    return f"{name} ({', '.join(ext) or 'no vector extensions listed'}), {os.cpu_count()} cores"


def describe() -> str:
    """One line: the CPU, the core's SIMD path, torch's capability, the load."""
    from safenav import _core

    parts = [f"CPU: {cpu_name()}", f"safenav SIMD path: {_core.simd_path()}"]
    try:
        import torch

        parts.append(f"torch {torch.__version__} {torch.backends.cpu.get_cpu_capability()}")
    except ImportError:
        pass
    parts.append(f"load {os.getloadavg()[0]:.2f}")
    return "; ".join(parts)


def print_machine() -> None:
    print(describe(), flush=True)
