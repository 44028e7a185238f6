"""Which machine's arithmetic a log was written with: a fingerprint of what decides the last bits of a float.

A replay re-runs the estimator and the controller on a log's inputs. On the machine that flew it (same CPU, same
numpy and BLAS builds, so the same SIMD code paths) it reproduces every logged float exactly; elsewhere numpy's
runtime dispatch picks other kernels (AVX-512 or AVX2 versions of sin, exp, matmul; another OpenBLAS kernel), whose
results differ in the last bits (2.8e-17 on a command, measured on an AMD EPYC guest replaying an Intel-made log).
The metadata of every log records `numerics_fingerprint()` (FlightMetadata.versions["numerics"]) so a replay knows
which of the two it is doing: exact, or within `CROSS_MACHINE_TOLERANCE`.
"""

from __future__ import annotations

import hashlib
import json
import platform
from functools import cache
from importlib import metadata as package_metadata
from pathlib import Path
from typing import Any

# Across machines a replay may differ by rounding only: a few ulps of O(1) states and commands, compounded over a
# flight's ticks (the 2.8e-17 measured is ~1 ulp of 0.25), far below any physical effect (1e-12 N, 1e-12 m).
CROSS_MACHINE_TOLERANCE = 1e-12
# The packages whose compiled code does the flight's arithmetic (the estimator, the model, OSQP's QP).
NUMERIC_PACKAGES = ("numpy", "scipy", "osqp")


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU's model name ("AMD EPYC 7B13"), or "unknown CPU" where /proc/cpuinfo does not say."""
    try:
        lines = cpuinfo.read_text().splitlines()
    except OSError:
        return "unknown CPU"
    return next((line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")), "unknown CPU")


def numerics_parts() -> dict[str, Any]:
    """What the fingerprint is made of: architecture, CPU model, the SIMD features numpy dispatches on, the
    numeric packages' versions and the BLAS numpy was built with."""
    import numpy as np

    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features  # numpy >= 2
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core._multiarray_umath import __cpu_features__ as features
    blas = (getattr(np.__config__, "CONFIG", {}).get("Build Dependencies", {}).get("blas", {}))
    versions = {}
    for package in NUMERIC_PACKAGES:
        try:
            versions[package] = package_metadata.version(package)
        except package_metadata.PackageNotFoundError:
            versions[package] = None
    return {"machine": platform.machine(), "cpu": cpu_model(), "simd": sorted(k for k, on in features.items() if on),
            "packages": versions, "blas": f"{blas.get('name', '?')} {blas.get('version', '?')}"}


@cache
def numerics_fingerprint() -> str:
    """16 hex digits: equal on two machines whose CPU, SIMD dispatch, numpy, scipy, OSQP and BLAS all match."""
    text = json.dumps(numerics_parts(), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
