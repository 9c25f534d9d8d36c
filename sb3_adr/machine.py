"""The CPU numbers were computed on, and the code paths that numpy, its BLAS, torch and the C library chose there.

Results are bitwise repeatable on one machine, not across CPUs: numpy's ufuncs (``exp``, ``tanh``), the BLAS behind
``@``, torch's kernels and glibc's math functions (FMA or not) pick their code at run time by the CPU, and other
code can round some results differently in the last bit. A rollout or a training run can amplify such a bit into
other numbers: the same exported actors and seeds remade Ant's datasets exactly on an AMD EPYC (AVX2) but not
Walker2d's, both first made on an Intel Xeon whose kernels were not recorded; an AMD EPYC with AVX-512 remade
Walker2d's with OpenBLAS's ``SkylakeX`` kernels chosen (docs/datasets.md, "Remaking on another machine"). Datasets
made by ``sb3-adr datasets make`` and the records of ``benchmarks/run_all.py`` say where they were made, so that
such a difference can be explained, and :func:`kernel_settings` gives the environment variables with which a
wider CPU chooses a narrower one's kernels, so that it can remake that CPU's numbers.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import subprocess
import sys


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


def _numpy_umath():
    try:
        from numpy._core import _multiarray_umath as umath  # numpy >= 2
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core import _multiarray_umath as umath
    return umath


def _numpy_targets() -> tuple[list[str], list[str]]:
    """numpy's dispatch targets this process may run (narrowest first) and its build's baseline targets."""
    umath = _numpy_umath()
    features = getattr(umath, "__cpu_features__", {})
    supported = [name for name in getattr(umath, "__cpu_dispatch__", []) if features.get(name)]
    return supported, list(getattr(umath, "__cpu_baseline__", []))


def _numpy_simd() -> str | None:
    """The widest SIMD target numpy dispatches to here (e.g. ``X86_V3`` = AVX2, ``X86_V4``, ``AVX512_ICL``)."""
    supported, baseline = _numpy_targets()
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


# The variables that pin numpy's and torch's SIMD dispatch (read as they load; ``_capabilities`` reports what they
# chose), and OpenBLAS's core, which is judged from the CPU's flags instead.
_SIMD_PIN_VARIABLES = ("NPY_DISABLE_CPU_FEATURES", "ATEN_CPU_CAPABILITY")
_PIN_VARIABLES = (*_SIMD_PIN_VARIABLES, "OPENBLAS_CORETYPE")
_TORCH_ORDER = ("DEFAULT", "AVX2", "AVX512")  # torch's x86 capabilities, narrowest first
# OpenBLAS's x86-64 cores (as threadpoolctl names them) and the /proc/cpuinfo flags each needs: OPENBLAS_CORETYPE is
# not checked against the CPU (a core it cannot run crashes the process), and an unknown name is ignored.
_OPENBLAS_CORE_FLAGS = {
    "katmai": ("sse3",),
    "prescott": ("sse3",),
    "core2": ("ssse3",),
    "penryn": ("sse4_1",),
    "nehalem": ("sse4_2",),
    "sandybridge": ("avx",),
    "haswell": ("avx2", "fma"),
    "zen": ("avx2", "fma"),
    "skylakex": ("avx512f", "avx512cd", "avx512bw", "avx512dq", "avx512vl"),
    "cooperlake": ("avx512f", "avx512cd", "avx512bw", "avx512dq", "avx512vl", "avx512_bf16"),
}


def kernel_settings(wanted: dict[str, str | None]) -> tuple[dict[str, str], list[str]]:
    """Environment variables that make a new process on this machine choose the kernels ``wanted`` names.

    A CPU with AVX-512 also runs the AVX2 kernels of an older one: numpy (``NPY_DISABLE_CPU_FEATURES``), OpenBLAS
    (``OPENBLAS_CORETYPE``) and torch (``ATEN_CPU_CAPABILITY``) read these when they load, so they must be set
    before the process starts. With them an AVX-512 AMD EPYC remade, to the fingerprint, datasets first made on an
    AVX2 one (docs/datasets.md, "Remaking on another machine"). What this CPU can run is judged without the three
    variables (this process may have been started with some), so the settings also undo such pins. Kernels wider
    than this CPU's, OpenBLAS cores it cannot run, and another C library (or FMA where this CPU has it or not)
    cannot be chosen by a setting.

    :param wanted: kernels as :func:`cpu_kernels` returns them (a record's ``machine.kernels``); ``None`` or a
        missing key: no wish
    :return: (the variables to set on top of this process's environment; empty where it already chooses those
        kernels, the names of the kernels, e.g. ``["libm"]``, that no setting here gives)
    """
    here = cpu_kernels()
    capable = _unpinned_capabilities()
    settings: dict[str, str] = {}
    unreachable: list[str] = []
    choosers = {
        "numpy_simd": lambda target: _numpy_setting(target, capable["numpy_targets"], capable["numpy_baseline"]),
        "blas": _blas_setting,
        "torch_cpu": lambda capability: _torch_setting(capability, capable["torch_cpu"]),
    }
    for name, chooser in choosers.items():
        value = wanted.get(name)
        if value is None or value == here.get(name):
            continue
        found = chooser(value)
        if found is None:
            unreachable.append(name)
        else:
            settings.update(found)
    if wanted.get("libm") is not None and wanted.get("libm") != here.get("libm"):
        unreachable.append("libm")
    return settings, unreachable


@functools.cache
def _unpinned_capabilities() -> dict:
    """numpy's dispatch targets and torch's capability on this CPU with none of the pinning variables set:
    in this process where it was started without them, else in a new one."""
    if not any(os.environ.get(name) for name in _SIMD_PIN_VARIABLES):
        return _capabilities()
    code = "import json; from sb3_adr.machine import _capabilities; print(json.dumps(_capabilities()))"
    env = {name: value for name, value in os.environ.items() if name not in _PIN_VARIABLES}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(done.stdout)


def _capabilities() -> dict:
    """What numpy and torch can choose in this process (``_unpinned_capabilities`` runs it where none is pinned)."""
    supported, baseline = _numpy_targets()
    return {"numpy_targets": supported, "numpy_baseline": baseline, "torch_cpu": _torch_cpu()}


def _numpy_setting(target: str, supported: list[str], baseline: list[str]) -> dict[str, str] | None:
    """Turn off every dispatch target this CPU runs that is wider than ``target`` (numpy turns off only the ones
    named, not those above them; a baseline target cannot be turned off)."""
    if target in supported:
        wider = supported[supported.index(target) + 1 :]
    elif target in baseline:
        wider = supported
    else:
        return None
    return {"NPY_DISABLE_CPU_FEATURES": " ".join(wider)}


def _blas_setting(blas: str) -> dict[str, str] | None:
    """``openblas Haswell`` -> ``OPENBLAS_CORETYPE=Haswell`` (numpy's OpenBLAS has every core built in), for a
    core whose instructions this CPU has."""
    library, _, core = blas.partition(" ")
    needs = _OPENBLAS_CORE_FLAGS.get(core.lower())
    if library != "openblas" or needs is None:
        return None
    flags = set((_cpuinfo("flags") or "").split())
    return {"OPENBLAS_CORETYPE": core} if flags.issuperset(needs) else None


def _torch_setting(capability: str, capable: str | None) -> dict[str, str] | None:
    """``AVX2`` -> ``ATEN_CPU_CAPABILITY=avx2``, where this CPU runs that width."""
    if capability not in _TORCH_ORDER or capable not in _TORCH_ORDER:
        return None
    if _TORCH_ORDER.index(capability) > _TORCH_ORDER.index(capable):
        return None
    return {"ATEN_CPU_CAPABILITY": capability.lower()}
