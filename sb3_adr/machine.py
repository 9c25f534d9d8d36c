"""The CPU numbers were computed on, and the code paths that numpy, its BLAS, torch and the C library chose there.

Results are bitwise repeatable on one machine, not across CPUs: numpy's ufuncs (``exp``, ``tanh``), the BLAS behind
``@``, torch's kernels and glibc's math functions (FMA or not) pick their code at run time by the CPU, and other
code can round some results differently in the last bit. A rollout or a training run can amplify such a bit into
other numbers: the same exported actors and seeds remade Ant's datasets exactly on an AMD EPYC (AVX2) but not
Walker2d's, both first made on an Intel Xeon whose kernels were not recorded (docs/datasets.md, "Remaking on another
machine"). Datasets made by ``sb3-adr datasets make`` and the records of ``benchmarks/run_all.py`` say where they
were made, so that such a difference can be explained.
"""

from __future__ import annotations

import contextlib


def _cpuinfo(field: str) -> str | None:
    """The first ``field`` line of ``/proc/cpuinfo`` (``None`` where there is none, e.g. not on Linux)."""
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            return next((line.split(":", 1)[1].strip() for line in cpuinfo if line.startswith(field)), None)
    except OSError:
        return None


def cpu_model() -> str | None:
    """The CPU's model name from ``/proc/cpuinfo`` (``None`` where there is none, e.g. not on Linux)."""
    return _cpuinfo("model name")


def _numpy_simd() -> str | None:
    """The widest SIMD target numpy dispatches to here (e.g. ``X86_V3`` = AVX2, ``X86_V4``, ``AVX512_ICL``)."""
    try:
        from numpy._core import _multiarray_umath as umath  # numpy >= 2
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core import _multiarray_umath as umath
    dispatch = getattr(umath, "__cpu_dispatch__", None)
    features = getattr(umath, "__cpu_features__", None)
    if dispatch is None or features is None:  # pragma: no cover - numpy built without dispatch
        return None
    supported = [name for name in dispatch if features.get(name)]
    baseline = list(getattr(umath, "__cpu_baseline__", []))
    return (supported or baseline or [None])[-1]


def _blas() -> str | None:
    """The shared BLAS library loaded (numpy's OpenBLAS) and the kernel family it chose (e.g. ``openblas
    Haswell``); torch's own MKL is linked in and not seen here. Needs threadpoolctl (installed with
    scikit-learn, the ``bench`` extra), ``None`` without it."""
    try:
        import threadpoolctl
    except ImportError:
        return None
    with contextlib.suppress(Exception):  # threadpoolctl inspects loaded libraries; never fail a run for it
        found = [
            " ".join(str(part) for part in (info.get("internal_api"), info.get("architecture")) if part)
            for info in threadpoolctl.threadpool_info()
            if info.get("user_api") == "blas"
        ]
        return ", ".join(sorted(set(found))) or None
    return None


def _torch_cpu() -> str | None:
    """torch's CPU capability (``DEFAULT``, ``AVX2``, ``AVX512``): the width of its vectorised kernels."""
    import torch

    get = getattr(getattr(torch.backends, "cpu", None), "get_cpu_capability", None)
    return get() if get is not None else None


def _libm() -> str | None:
    """The C library and whether the CPU has FMA (e.g. ``glibc 2.36, FMA``): glibc's ``exp``, ``sin`` and the
    like, which MuJoCo's physics and Python's ``math`` call, come in FMA and non-FMA variants chosen by the CPU,
    and other glibc versions bring other variants; they can differ in the last bit."""
    import platform

    library, version = platform.libc_ver()
    if not library:
        return None
    flags = _cpuinfo("flags")
    fma = "" if flags is None else (", FMA" if "fma" in flags.split() else ", no FMA")
    return f"{library} {version}{fma}"


def cpu_kernels() -> dict[str, str | None]:
    """The code paths chosen at run time by numpy (``numpy_simd``), its BLAS (``blas``), torch (``torch_cpu``)
    and the C math library (``libm``): numbers computed with the same kernels round the same way.

    :return: ``{"numpy_simd": ..., "blas": ..., "torch_cpu": ..., "libm": ...}``, ``None`` where a library does
        not say
    """
    return {"numpy_simd": _numpy_simd(), "blas": _blas(), "torch_cpu": _torch_cpu(), "libm": _libm()}


def describe_machine() -> str:
    """One line for a dataset's description: the CPU and its kernels."""
    kernels = cpu_kernels()
    paths = ", ".join(f"{name} {value}" for name, value in kernels.items() if value is not None)
    return f"{cpu_model() or 'an unknown CPU'}" + (f" ({paths})" if paths else "")
