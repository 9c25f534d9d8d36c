"""sb3_adr.machine: where numbers were computed, down to the kernels that round them."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

from sb3_adr import machine

try:
    from numpy._core import _multiarray_umath as umath
except ImportError:  # numpy 1.x
    from numpy.core import _multiarray_umath as umath


def test_the_kernels_are_the_ones_numpy_and_torch_chose_here():
    kernels = machine.cpu_kernels()
    assert set(kernels) == {"numpy_simd", "blas", "torch_cpu", "libm"}
    # numpy's widest target that this CPU runs (a dispatch target it supports, else its baseline).
    supported = [name for name in umath.__cpu_dispatch__ if umath.__cpu_features__.get(name)]
    assert kernels["numpy_simd"] == (supported or list(umath.__cpu_baseline__))[-1]
    assert kernels["torch_cpu"] == torch.backends.cpu.get_cpu_capability()
    np.ones((4, 4)) @ np.ones(4)  # the BLAS is loaded with numpy; threadpoolctl comes with the bench extra
    assert isinstance(kernels["blas"], str) and kernels["blas"]


def test_without_threadpoolctl_the_blas_is_unknown_not_an_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "threadpoolctl", None)  # import fails
    assert machine.cpu_kernels()["blas"] is None


def test_the_description_names_the_cpu_and_its_kernels(monkeypatch):
    monkeypatch.setattr(machine, "cpu_model", lambda: "Some CPU")
    monkeypatch.setattr(machine, "cpu_kernels", lambda: {"numpy_simd": "X86_V4", "blas": None, "torch_cpu": "AVX512"})
    assert machine.describe_machine() == "Some CPU (numpy_simd X86_V4, torch_cpu AVX512)"
    monkeypatch.setattr(machine, "cpu_model", lambda: None)
    monkeypatch.setattr(machine, "cpu_kernels", lambda: {"numpy_simd": None, "blas": None, "torch_cpu": None})
    assert machine.describe_machine() == "an unknown CPU"


def test_the_c_library_and_fma_are_named_they_choose_the_physics_math():
    library, version = platform.libc_ver()
    libm = machine.cpu_kernels()["libm"]
    if not library:
        assert libm is None
        return
    assert libm.startswith(f"{library} {version}")
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        flags = next(line for line in cpuinfo.read_text().splitlines() if line.startswith("flags")).split()
        assert libm.endswith(", FMA" if "fma" in flags else ", no FMA")


def _kernels_in_a_new_process(settings):
    code = (
        "import json, numpy as np; np.ones((4, 4)) @ np.ones(4); "
        "from sb3_adr.machine import cpu_kernels; print(json.dumps(cpu_kernels()))"
    )
    env = {**os.environ, **settings}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(done.stdout)


def test_the_kernels_of_this_machine_need_no_setting():
    assert machine.kernel_settings(machine.cpu_kernels()) == ({}, [])
    assert machine.kernel_settings({}) == ({}, [])


def test_the_settings_make_a_new_process_choose_narrower_kernels():
    """numpy's baseline, OpenBLAS's Sandybridge core and torch's DEFAULT run on every x86-64 CPU that numpy's wheel
    runs on: asked for, a new process started with the settings reports them."""
    baseline = list(umath.__cpu_baseline__)[-1]
    wanted = {"numpy_simd": baseline, "blas": "openblas Sandybridge", "torch_cpu": "DEFAULT"}
    settings, unreachable = machine.kernel_settings(wanted)
    assert unreachable == []
    reported = _kernels_in_a_new_process(settings)
    assert {name: reported[name] for name in wanted} == wanted


def test_kernels_wider_than_this_cpu_and_another_c_library_are_said_to_be_out_of_reach(monkeypatch):
    monkeypatch.setattr(machine, "_torch_cpu", lambda: "AVX2")
    monkeypatch.setattr(machine, "cpu_kernels", lambda: {"numpy_simd": "X86_V3", "torch_cpu": "AVX2", "libm": "a"})
    wanted = {"numpy_simd": "NO_SUCH_TARGET", "blas": "mkl", "torch_cpu": "AVX512", "libm": "glibc 1.0, no FMA"}
    assert machine.kernel_settings(wanted) == ({}, ["numpy_simd", "blas", "torch_cpu", "libm"])
    monkeypatch.setattr(machine, "_cpuinfo", lambda field: "fpu avx2")  # no avx512f
    assert machine.kernel_settings({"blas": "openblas SkylakeX"}) == ({}, ["blas"])
